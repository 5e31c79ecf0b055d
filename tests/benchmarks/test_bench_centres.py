"""The closed-loop centre benchmark's denominator: plants the bar can reach in the drive."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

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


def test_plants_between_the_bar_and_the_cameras_footprint_at_the_start_are_not_counted() -> None:
    # The nominal camera sees the ground from 0.083 m ahead of the bar: with the cart at 0.3, a
    # plant at 0.37 is already behind the footprint and reaches the bar unseen.
    truth = np.array([[0.30, 0.0], [0.37, 0.0], [0.39, 0.0], [5.0, 0.0]])
    got = reachable_plants(
        truth, x_first_m=0.3, x_last_m=9.7, min_x_m=-0.02, reach_y_m=(-0.35, 0.35), view_near_x_m=0.083
    )
    assert got.tolist() == [False, False, True, True]


def test_plants_the_bar_reaches_past_the_cameras_side_are_not_counted() -> None:
    # A 0.7 m strip under the nominal camera (it sees 0.653 m): the bar reaches +-0.35 m, the
    # camera +-0.3265 m, and a plant between the two is never seen.
    truth = np.array([[5.0, 0.30], [5.0, 0.33], [5.0, -0.34], [5.0, -0.32]])
    got = reachable_plants(
        truth, x_first_m=0.3, x_last_m=9.7, min_x_m=-0.02, reach_y_m=(-0.35, 0.35), view_y_m=(-0.3265, 0.3265)
    )
    assert got.tolist() == [True, False, False, True]


def test_the_cameras_view_across_the_strip_is_its_footprints_width() -> None:
    from bench_centres import view_y_range_m

    from calib.model import default_camera

    y0, y1 = view_y_range_m(default_camera(warn=False))
    assert y0 < 0 < y1
    assert 0.6 < y1 - y0 < 0.7  # 0.653 m at the nominal 0.5 m height
    assert y0 == pytest.approx(-y1, abs=1e-3)


def test_the_footprints_near_edge_is_where_the_daemons_camera_starts_seeing() -> None:
    from bench_centres import view_near_x_m

    from calib.model import default_camera

    at_bar = default_camera(camera_xy_cart_m=(0.0, 0.0), warn=False)
    ahead = default_camera(camera_xy_cart_m=(0.3, 0.0), warn=False)
    # The nominal footprint reaches 0.217 m either side of the camera along the cart: its near
    # edge (not its centre) moves with the camera.
    assert abs(view_near_x_m(at_bar) + 0.2173) < 1e-3
    assert abs(view_near_x_m(ahead) - 0.0827) < 1e-3
