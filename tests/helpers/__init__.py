"""What several test files share (on ``sys.path`` through pytest's ``pythonpath = ["tests"]``):

- wait.py: ``wait_until``, a bounded poll;
- daemon.py: the config overrides that make a loopback daemon send every detection;
- tiny_model.py: configs/tiny_test.toml narrowed to the cart's backbone (export and edge tests);
- synthetic_plants.py: plants with known skeletons and centres (``star``, ``random_plant``) for
  the decoder and metric tests (and benchmarks/bench_decoder.py, bench_mask_resolution.py).
"""
