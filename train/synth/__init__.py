"""Synthetic data (paper III-A): background synthesis, recombination, NSPM, datasets."""
