"""The pixel <-> ground model: conventions, round trips, footprint, rescaling, validation."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
from calib_synthetic import IMAGE_SIZE_WH, TRUE_DIST, TRUE_K, true_camera

from calib.errors import CalibrationError
from calib.frames import ROTATION_CART_FROM_CAM_DOWN, downward_mount_rotation, is_rotation, yaw_of_mount_deg
from calib.model import (
    NOMINAL_FOCAL_LENGTH_MM,
    NOMINAL_SENSOR_WIDTH_MM,
    CameraModel,
    UncalibratedCameraWarning,
    default_camera,
)
from calib.sensitivity import uncalibrated_pose_errors


def _image_grid(model: CameraModel, n: int = 25) -> np.ndarray:
    w, h = model.image_size_wh
    u, v = np.meshgrid(np.linspace(-0.5, w - 0.5, n), np.linspace(-0.5, h - 0.5, n))
    return np.stack([u.ravel(), v.ravel()], axis=1)


def test_default_camera_warns_loudly_and_is_not_calibrated() -> None:
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        model = default_camera()
    assert any(issubclass(w.category, UncalibratedCameraWarning) for w in caught)
    assert not model.is_calibrated and not model.intrinsics_calibrated and not model.pose_calibrated
    assert model.image_size_wh == (1200, 800)
    assert model.height_m == pytest.approx(0.5)
    assert model.tilt_deg == pytest.approx(0.0)
    f_px = NOMINAL_FOCAL_LENGTH_MM / NOMINAL_SENSOR_WIDTH_MM * 1200
    assert model.m_per_px_at_centre() == pytest.approx(0.5 / f_px, rel=1e-9)


def test_default_mount_axes_image_up_is_forward_image_right_is_right() -> None:
    model = default_camera((1200, 800), 0.5)
    centre = model.image_centre_px()
    ahead, right = model.ground_to_pixel(np.array([[0.1, 0.0], [0.0, 0.1]]))
    assert ahead[0] == pytest.approx(centre[0]) and ahead[1] < centre[1] - 100
    assert right[1] == pytest.approx(centre[1]) and right[0] > centre[0] + 100
    # The image centre looks straight down at the ground under the camera.
    np.testing.assert_allclose(model.pixel_to_ground(centre[None, :]), [[0.0, 0.0]], atol=1e-12)
    assert is_rotation(ROTATION_CART_FROM_CAM_DOWN)
    # A mount turned 90° to the right: image up points to cart right.
    turned = default_camera((1200, 800), 0.5, yaw_deg=90.0)
    assert yaw_of_mount_deg(turned.rotation_cart_from_cam) == pytest.approx(90.0)
    up = turned.ground_to_pixel(np.array([[0.0, 0.1]]))[0]
    assert up[1] < centre[1] - 100 and up[0] == pytest.approx(centre[0])


def test_pitch_and_roll_lean_the_optical_axis_forward_and_right() -> None:
    forward = downward_mount_rotation(pitch_deg=10.0)
    rightward = downward_mount_rotation(roll_deg=10.0)
    assert forward[:, 2] @ [1.0, 0.0, 0.0] == pytest.approx(math.sin(math.radians(10.0)))
    assert rightward[:, 2] @ [0.0, 1.0, 0.0] == pytest.approx(math.sin(math.radians(10.0)))


@pytest.mark.parametrize(("pitch", "roll", "yaw"), [(0.0, 0.0, 0.0), (4.0, -3.0, 0.0), (12.0, 5.0, 30.0)])
def test_pixel_ground_pixel_round_trip_below_0_01_px(pitch: float, roll: float, yaw: float) -> None:
    model = true_camera(height_m=0.5, pitch_deg=pitch, roll_deg=roll, yaw_deg=yaw)
    uv = _image_grid(model)
    xy = model.pixel_to_ground(uv)
    assert np.all(np.isfinite(xy))
    back = model.ground_to_pixel(xy)
    assert np.max(np.linalg.norm(back - uv, axis=1)) < 0.01
    # And the other way, over the footprint.
    again = model.pixel_to_ground(back)
    assert np.max(np.linalg.norm(again - xy, axis=1)) < 1e-5


def test_empty_input_gives_empty_output() -> None:
    model = true_camera(height_m=0.5, pitch_deg=2.0, roll_deg=1.0)
    assert model.pixel_to_ground(np.zeros((0, 2))).shape == (0, 2)
    assert model.ground_to_pixel(np.zeros((0, 2))).shape == (0, 2)
    assert model.pixel_to_ground([]).shape == (0, 2)
    assert model.pixel_rays_cart(np.zeros((0, 2))).shape == (0, 3)
    with pytest.raises(CalibrationError, match=r"\[N, 2\]"):
        model.pixel_to_ground(np.zeros((3, 3)))


def test_tilted_camera_footprint_is_the_expected_trapezoid() -> None:
    """Pitch θ forward at height h, pinhole: the corner rays worked out by hand."""
    height, theta_deg, w, h = 0.5, 20.0, 1200, 800
    model = default_camera((w, h), height).with_pose(
        rotation_cart_from_cam=downward_mount_rotation(pitch_deg=theta_deg),
        camera_position_cart_m=[0.0, 0.0, -height],
        ground_z_cart_m=0.0,
        pose_calibrated=True,
    )
    f, cx, cy = model.camera_matrix[0, 0], model.camera_matrix[0, 2], model.camera_matrix[1, 2]
    s, c = math.sin(math.radians(theta_deg)), math.cos(math.radians(theta_deg))
    expected = []
    for u, v in [(-0.5, -0.5), (w - 0.5, -0.5), (w - 0.5, h - 0.5), (-0.5, h - 0.5)]:
        xn, yn = (u - cx) / f, (v - cy) / f
        # Camera ray (xn, yn, 1) in the default mount is (-yn, xn, 1) in the cart; pitched about +y.
        denom = s * yn + c
        expected.append([height * (s - c * yn) / denom, height * xn / denom])
    foot = model.footprint_cart_m()
    np.testing.assert_allclose(foot, expected, atol=1e-9)
    top_left, top_right, bottom_right, bottom_left = foot
    assert top_left[0] == pytest.approx(top_right[0]) and bottom_left[0] == pytest.approx(bottom_right[0])
    far_width, near_width = top_right[1] - top_left[1], bottom_right[1] - bottom_left[1]
    assert far_width > near_width * 1.2  # a trapezoid, wider ahead
    # The far edge lies at h·tan(θ + half the vertical field of view).
    half_fov = math.atan((cy + 0.5) / f)
    assert top_left[0] == pytest.approx(height * math.tan(math.radians(theta_deg) + half_fov), rel=1e-9)


def test_pixel_above_the_horizon_is_nan() -> None:
    model = default_camera((1200, 800), 0.5).with_pose(
        rotation_cart_from_cam=downward_mount_rotation(pitch_deg=80.0),
        camera_position_cart_m=[0.0, 0.0, -0.5],
        ground_z_cart_m=0.0,
        pose_calibrated=True,
    )
    xy = model.pixel_to_ground(np.array([[600.0, 0.0], [600.0, 799.0]]))
    assert np.all(np.isnan(xy[0])) and np.all(np.isfinite(xy[1]))


def test_rescaled_keeps_ground_points_and_refuses_another_aspect() -> None:
    model = true_camera(height_m=0.5, pitch_deg=3.0, roll_deg=1.0)
    double = model.rescaled((1280, 960))
    xy = model.pixel_to_ground(_image_grid(model, 7))
    np.testing.assert_allclose(
        double.ground_to_pixel(xy), (model.ground_to_pixel(xy) + 0.5) * 2 - 0.5, atol=1e-9
    )
    assert model.rescaled(IMAGE_SIZE_WH) is model
    with pytest.raises(CalibrationError, match="aspect ratio") as info:
        model.rescaled((1280, 720))
    assert info.value.key == "image_size"


@pytest.mark.parametrize(
    ("change", "key"),
    [
        ({"camera_matrix": np.eye(2)}, "camera_matrix"),
        ({"camera_matrix": -TRUE_K}, "camera_matrix"),
        ({"distortion": np.zeros(7)}, "distortion_coefficients"),
        ({"image_size_wh": (0, 480)}, "image_size"),
        ({"rotation_cart_from_cam": np.eye(3) * 2}, "rotation_cart_from_cam"),
        ({"camera_position_cart_m": np.array([0.0, 0.0, 0.5])}, "camera_position_cart_m"),
        ({"rotation_cart_from_cam": np.diag([1.0, -1.0, -1.0])}, "rotation_cart_from_cam"),
    ],
)
def test_invalid_models_are_refused_with_the_field(change: dict[str, object], key: str) -> None:
    fields: dict[str, object] = {
        "camera_matrix": TRUE_K,
        "distortion": TRUE_DIST,
        "image_size_wh": IMAGE_SIZE_WH,
        **change,
    }
    with pytest.raises(CalibrationError) as info:
        CameraModel(**fields)  # type: ignore[arg-type]
    assert info.value.key == key


def test_uncalibrated_pose_errors_match_the_geometry() -> None:
    """1° tilt at 0.5 m moves the centre by h·tan(1°); 1 cm of height moves a corner by r·Δh/h."""
    model = default_camera((1200, 800), 0.5)
    tilt_fwd, tilt_right, higher, lower = uncalibrated_pose_errors(model, tilt_deg=1.0, height_error_m=0.01)
    assert tilt_fwd.centre_mm == pytest.approx(500 * math.tan(math.radians(1.0)), rel=1e-6)
    assert tilt_right.centre_mm == pytest.approx(500 * math.tan(math.radians(1.0)), rel=1e-6)
    corner_radius_m = float(np.linalg.norm(model.footprint_cart_m()[0]))
    assert higher.centre_mm == pytest.approx(0.0, abs=1e-9)
    assert higher.max_mm == pytest.approx(corner_radius_m * 0.01 / 0.5 * 1000, rel=1e-6)
    assert lower.max_mm == pytest.approx(higher.max_mm, rel=1e-6)
    assert tilt_right.max_mm > tilt_right.centre_mm
