"""nutsedge edge: the on-cart runtime (torch-free)."""
