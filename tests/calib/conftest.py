"""Fixtures of the calib tests (the data is drawn in calib_synthetic)."""

from __future__ import annotations

import warnings

import pytest
from calib_synthetic import SyntheticViews, render_calibration_views

from calib.boards import CharucoSpec, ChessboardSpec


@pytest.fixture(scope="session")
def chessboard_views() -> SyntheticViews:
    return render_calibration_views(ChessboardSpec(inner_corners_wh=(9, 6), square_m=0.03), 10, seed=1)


@pytest.fixture(scope="session")
def charuco_views() -> SyntheticViews:
    board = CharucoSpec(squares_wh=(7, 5), square_m=0.04, marker_m=0.03)
    # Close enough that the board reaches the image corners, where the distortion is largest.
    return render_calibration_views(board, 10, seed=2, distance_m=(0.26, 0.36), target_offset_m=0.07)


@pytest.fixture(autouse=True)
def _uncalibrated_warnings_are_expected() -> None:
    # Nominal models are built on purpose in many tests; the warning itself is tested once.
    warnings.filterwarnings("ignore", message="CAMERA NOT CALIBRATED")
