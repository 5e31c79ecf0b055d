"""Training: TOML config, data loading, the (two-stage) loop, checkpoints, distributed runs."""
