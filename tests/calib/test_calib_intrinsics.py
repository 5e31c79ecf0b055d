"""Intrinsic calibration: the real photos in ../shared, and synthetic views with a known lens."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from calib_synthetic import CHESSBOARD_PHOTOS, IMAGE_SIZE_WH, TRUE_DIST, TRUE_K, SyntheticViews, detect_all

from calib.boards import ChessboardSpec
from calib.capture import iter_folder
from calib.errors import CalibrationError
from calib.intrinsics import calibrate_intrinsics, detect_views


@pytest.fixture(scope="module")
def shared_photos() -> list[tuple[str, np.ndarray]]:
    if not CHESSBOARD_PHOTOS.is_dir():
        pytest.skip(f"{CHESSBOARD_PHOTOS} is absent: the real chessboard photos are not on this machine")
    return list(iter_folder(CHESSBOARD_PHOTOS))


def test_shared_photos_give_the_known_rms_and_focal_length(
    shared_photos: list[tuple[str, np.ndarray]],
) -> None:
    board = ChessboardSpec(inner_corners_wh=(9, 6), square_m=0.025)
    detections, missing, size = detect_views(shared_photos, board)
    assert size == (640, 480)
    result = calibrate_intrinsics(detections, size, not_found=missing)
    print(result.report())
    assert len(detections) == 13 and not missing
    assert result.rms_px == pytest.approx(0.41, abs=0.05)
    assert result.camera_matrix[0, 0] == pytest.approx(536.0, abs=3.0)
    assert result.camera_matrix[1, 1] == pytest.approx(536.0, abs=3.0)
    assert set(result.per_view_rms_px) == {name for name, _ in shared_photos}
    # The per-view RMS values combine into the overall RMS (equal point counts per view).
    combined = np.sqrt(np.mean(np.square(list(result.per_view_rms_px.values()))))
    assert combined == pytest.approx(result.rms_px, rel=1e-3)


def _assert_recovers_true_lens(views: SyntheticViews) -> None:
    detections = detect_all(views)
    assert len(detections) >= len(views.images) - 1, "the board was missed in rendered views"
    result = calibrate_intrinsics(detections, IMAGE_SIZE_WH)
    k = result.camera_matrix
    index = ([0, 0, 1, 1], [0, 2, 1, 2])
    print(result.report(), "\nrelative error of fx, cx, fy, cy:", k[index] / TRUE_K[index] - 1)
    for i, j in [(0, 0), (1, 1), (0, 2), (1, 2)]:
        assert k[i, j] == pytest.approx(TRUE_K[i, j], rel=0.01), (i, j)
    assert result.rms_px < 0.3
    # The lens itself: inside the image (not extrapolated past its edges) the recovered model
    # projects like the true one to < 2 px (a wrong distortion fit is off by 10+ px there).
    grid = np.stack(np.meshgrid(np.linspace(-0.45, 0.45, 9), np.linspace(-0.33, 0.33, 9)), -1).reshape(-1, 2)

    points = np.column_stack([grid, np.ones(len(grid))])
    true_px, _ = cv2.projectPoints(points, np.zeros(3), np.zeros(3), TRUE_K, TRUE_DIST)
    got_px, _ = cv2.projectPoints(points, np.zeros(3), np.zeros(3), k, result.distortion)
    lens_error_px = np.linalg.norm(true_px - got_px, axis=-1)
    print(f"lens reprojection error inside the image: max {lens_error_px.max():.3f} px")
    assert np.max(lens_error_px) < 2.0


def test_synthetic_chessboard_views_recover_k_within_1_percent(chessboard_views: SyntheticViews) -> None:
    _assert_recovers_true_lens(chessboard_views)


def test_synthetic_charuco_views_recover_k_within_1_percent(charuco_views: SyntheticViews) -> None:
    _assert_recovers_true_lens(charuco_views)


def test_views_without_a_board_are_listed_not_fatal(chessboard_views: SyntheticViews) -> None:
    images = list(chessboard_views.images.items())[:6]
    blank = np.full_like(images[0][1], 128)
    images.insert(2, ("blank.png", blank))
    detections, missing, size = detect_views(images, chessboard_views.board)
    assert missing == ["blank.png"]
    result = calibrate_intrinsics(detections, size or IMAGE_SIZE_WH, not_found=missing)
    assert result.not_found == ("blank.png",)
    assert "blank.png" in result.report()


def test_too_few_views_is_a_clear_error(chessboard_views: SyntheticViews) -> None:
    detections = dict(list(detect_all(chessboard_views).items())[:3])
    with pytest.raises(CalibrationError, match="found in 3 view") as info:
        calibrate_intrinsics(detections, IMAGE_SIZE_WH, not_found=["a.png", "b.png"])
    assert "at least 5" in str(info.value)


def test_mixed_image_sizes_are_refused(chessboard_views: SyntheticViews) -> None:
    first = next(iter(chessboard_views.images.values()))
    with pytest.raises(CalibrationError, match="calibrate one camera mode"):
        detect_views([("a", first), ("b", first[:240, :320])], chessboard_views.board)
