"""The closed-loop centre benchmark's denominator: plants the bar can reach in the drive."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))
from bench_centres import reachable_plants


def test_plants_behind_the_start_past_the_end_or_out_of_reach_are_not_counted() -> None:
    truth = np.array(
        [
            [0.10, 0.0],  # behind the bar when the cart starts at 0.3
            [0.29, 0.0],  # 1 cm behind the bar: still sendable (min_x = -0.02)
            [0.27, 0.0],  # 3 cm behind: past
            [5.00, 0.30],  # inside the reach
            [5.00, -0.40],  # outside it
            [9.70, 0.0],  # the bar reaches it at the last frame
            [9.90, 0.0],  # the drive ends before the bar gets there
        ]
    )
    got = reachable_plants(truth, x_first_m=0.3, x_last_m=9.7, min_x_m=-0.02, reach_y_m=(-0.35, 0.35))
    assert got.tolist() == [False, True, False, True, False, True, False]
