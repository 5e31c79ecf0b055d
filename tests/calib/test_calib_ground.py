"""Ground calibration: a board on the ground, rendered through a known tilted camera, is recovered."""

from __future__ import annotations

import numpy as np
import pytest
from calib_synthetic import IMAGE_SIZE_WH, SyntheticViews, detect_all, render_ground_view, true_camera

from calib.boards import BoardDetection, CharucoSpec, ChessboardSpec
from calib.errors import CalibrationError
from calib.frames import downward_mount_rotation
from calib.ground import calibrate_ground, observe_ground
from calib.intrinsics import calibrate_intrinsics
from calib.model import CameraModel

CHESSBOARD = ChessboardSpec(inner_corners_wh=(9, 6), square_m=0.03)
CHARUCO = CharucoSpec(squares_wh=(7, 5), square_m=0.04, marker_m=0.03)


def _nominal_pose(camera: CameraModel) -> CameraModel:
    """The true intrinsics with a wrong, nominal pose: what `calib ground` starts from."""
    return camera.with_pose(
        rotation_cart_from_cam=downward_mount_rotation(),
        camera_position_cart_m=[0.0, 0.0, -0.3],
        ground_z_cart_m=0.2,
        pose_calibrated=False,
    )


@pytest.mark.parametrize(
    ("board", "pitch", "roll", "yaw"),
    [(CHESSBOARD, 3.0, 0.0, 0.0), (CHESSBOARD, 0.0, -2.0, 0.0), (CHARUCO, 2.0, 1.5, 90.0)],
)
def test_height_and_tilt_are_recovered(
    board: ChessboardSpec | CharucoSpec, pitch: float, roll: float, yaw: float
) -> None:
    truth = true_camera(height_m=0.48, pitch_deg=pitch, roll_deg=roll, yaw_deg=yaw)
    image = render_ground_view(truth, board)
    detection = board.detect(image)
    assert detection is not None
    model, observation = calibrate_ground(
        detection,
        _nominal_pose(truth),
        camera_xy_cart_m=(0.12, -0.05),
        ground_z_cart_m=0.2,
        yaw_deg=yaw,
        yaw_from_board=isinstance(board, CharucoSpec),
    )
    height_error_mm = abs(observation.height_m - 0.48) * 1000
    tilt_error_deg = abs(observation.tilt_deg - truth.tilt_deg)
    uv = np.random.default_rng(0).uniform([0, 0], [640, 480], (200, 2))
    ground_error_mm = 1000 * np.max(
        np.linalg.norm(model.pixel_to_ground(uv) - truth.pixel_to_ground(uv), axis=1)
    )
    print(
        f"{type(board).__name__} pitch {pitch} roll {roll} yaw {yaw}: height error {height_error_mm:.3f} mm, "
        f"tilt error {tilt_error_deg:.4f}°, max ground error {ground_error_mm:.3f} mm, "
        f"board RMS {observation.reprojection_rms_px:.3f} px"
    )
    assert height_error_mm < 2.0
    assert tilt_error_deg < 0.2
    assert model.height_m == pytest.approx(observation.height_m)
    assert model.pose_calibrated and model.is_calibrated
    np.testing.assert_allclose(model.camera_position_cart_m[:2], [0.12, -0.05])
    # Pitch- or roll-only mounts (and a board along the cart) fix the whole rotation, so the
    # pixel -> ground map itself is recovered.
    assert ground_error_mm < 3.0


def test_board_thickness_adds_to_the_height() -> None:
    truth = true_camera(height_m=0.5, pitch_deg=1.0, roll_deg=0.0)
    detection = CHESSBOARD.detect(render_ground_view(truth, CHESSBOARD))
    assert detection is not None
    thin = observe_ground(detection, truth)
    thick = observe_ground(detection, truth, board_thickness_m=0.004)
    assert thick.height_m - thin.height_m == pytest.approx(0.004)
    with pytest.raises(CalibrationError, match="thickness"):
        observe_ground(detection, truth, board_thickness_m=-0.01)


def test_too_few_points_are_refused() -> None:
    truth = true_camera(height_m=0.5, pitch_deg=0.0, roll_deg=0.0)
    few = BoardDetection(object_points_m=np.zeros((3, 3)), image_points_px=np.zeros((3, 2)))
    with pytest.raises(CalibrationError, match="at least 4"):
        observe_ground(few, truth)


def test_end_to_end_with_calibrated_intrinsics(chessboard_views: SyntheticViews) -> None:
    """Intrinsics calibrated from rendered views, then the ground: the pose is still recovered."""
    result = calibrate_intrinsics(detect_all(chessboard_views), IMAGE_SIZE_WH)
    truth = true_camera(height_m=0.45, pitch_deg=2.0, roll_deg=0.0)
    detection = CHESSBOARD.detect(render_ground_view(truth, CHESSBOARD, seed=5))
    assert detection is not None
    calibrated = result.to_camera(pose_from=_nominal_pose(truth))
    model, observation = calibrate_ground(
        detection, calibrated, camera_xy_cart_m=(0.12, -0.05), ground_z_cart_m=0.2
    )
    print(
        f"end to end: height error {(observation.height_m - 0.45) * 1000:.3f} mm, "
        f"tilt error {observation.tilt_deg - truth.tilt_deg:.4f}°"
    )
    assert abs(observation.height_m - 0.45) < 0.002
    assert abs(observation.tilt_deg - truth.tilt_deg) < 0.2
    assert model.is_calibrated and model.rms_reprojection_px == pytest.approx(result.rms_px)
