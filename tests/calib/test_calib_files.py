"""Camera files (FileStorage YAML) and ROS camera_info: round trips and refusals."""

from __future__ import annotations

import re
from pathlib import Path

import cv2
import numpy as np
import pytest
from calib_synthetic import true_camera

from calib.camera_file import FORMAT_ID, load_camera, save_camera
from calib.errors import CalibrationError
from calib.model import CameraModel, UncalibratedCameraWarning, default_camera
from calib.ros_camera_info import export_ros_camera_info, import_ros_camera_info

# The example of the ROS camera_calibration_parsers documentation (a 640x480 camera).
ROS_EXAMPLE = """image_width: 640
image_height: 480
camera_name: narrow_stereo
camera_matrix:
  rows: 3
  cols: 3
  data: [414.287922, 0.000000, 382.549277, 0.000000, 414.306025, 230.875006, 0.000000, 0.000000, 1.000000]
distortion_model: plumb_bob
distortion_coefficients:
  rows: 1
  cols: 5
  data: [-0.278237, 0.060377, 0.000190, 0.000068, 0.000000]
rectification_matrix:
  rows: 3
  cols: 3
  data: [1.000000, 0.000000, 0.000000, 0.000000, 1.000000, 0.000000, 0.000000, 0.000000, 1.000000]
projection_matrix:
  rows: 3
  cols: 4
  data: [297.468811, 0.000000, 384.323590, 0.000000, 0.000000, 344.212677, 227.592364, 0.000000, 0.000000, 0.000000, 1.000000, 0.000000]
"""


def _calibrated() -> CameraModel:
    import dataclasses

    return dataclasses.replace(
        true_camera(height_m=0.47, pitch_deg=2.5, roll_deg=-1.0, yaw_deg=3.0),
        rms_reprojection_px=0.123,
        calibrated_at="2025-06-01T10:00:00+00:00",
    )


def _assert_same(a: CameraModel, b: CameraModel) -> None:
    np.testing.assert_allclose(a.camera_matrix, b.camera_matrix, rtol=1e-12)
    np.testing.assert_allclose(a.distortion, b.distortion, rtol=1e-12)
    np.testing.assert_allclose(a.rotation_cart_from_cam, b.rotation_cart_from_cam, atol=1e-12)
    np.testing.assert_allclose(a.camera_position_cart_m, b.camera_position_cart_m, atol=1e-12)
    assert a.image_size_wh == b.image_size_wh
    assert a.ground_z_cart_m == pytest.approx(b.ground_z_cart_m)


def test_camera_file_round_trip(tmp_path: Path) -> None:
    model = _calibrated()
    path = save_camera(model, tmp_path / "camera.yaml")
    loaded = load_camera(path)
    _assert_same(model, loaded)
    assert loaded.is_calibrated
    assert loaded.rms_reprojection_px == pytest.approx(0.123)
    assert loaded.calibrated_at == "2025-06-01T10:00:00+00:00"
    # It is plain OpenCV FileStorage: any OpenCV program reads K back.
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    np.testing.assert_allclose(fs.getNode("camera_matrix").mat(), model.camera_matrix)
    assert fs.getNode("format").string() == FORMAT_ID
    fs.release()


def test_loading_a_nominal_file_warns(tmp_path: Path) -> None:
    path = save_camera(default_camera((640, 480)), tmp_path / "nominal.yaml")
    with pytest.warns(UncalibratedCameraWarning, match="CAMERA NOT CALIBRATED"):
        loaded = load_camera(path)
    assert not loaded.is_calibrated


def test_load_rescales_to_the_live_size_or_refuses(tmp_path: Path) -> None:
    path = save_camera(_calibrated(), tmp_path / "camera.yaml")
    big = load_camera(path, image_size_wh=(1280, 960))
    assert big.image_size_wh == (1280, 960)
    assert big.camera_matrix[0, 0] == pytest.approx(2 * 600.0)
    with pytest.raises(CalibrationError, match="aspect ratio"):
        load_camera(path, image_size_wh=(1280, 720))


def _rewrite(path: Path, old_pattern: str, new: str) -> None:
    text = path.read_text()
    changed, count = re.subn(old_pattern, new, text, count=1)
    assert count == 1, old_pattern
    path.write_text(changed)


@pytest.mark.parametrize(
    ("old", "new", "key"),
    [
        ("camera_matrix:", "camera_matrixx:", "camera_matrix"),
        ("intrinsics_calibrated: 1", "intrinsics_calibrated: yes", "intrinsics_calibrated"),
        ("distortion_coefficients:", "dist:", "distortion_coefficients"),
        ("image_width: 640", "image_width: -3", "image_width"),
        ("image_height: 480", 'image_height: "480"', "image_height"),
        ("ground_z_cart_m: .*", 'ground_z_cart_m: "high"', "ground_z_cart_m"),
        (f"format: {FORMAT_ID}", "format: other/2", "format"),
        (
            r"rotation_cart_from_cam: !!opencv-matrix\n(   .*\n)+",
            "rotation_cart_from_cam: 7\n",
            "rotation_cart_from_cam",
        ),
        (r"   rows: 3\n   cols: 1", "   rows: 1\n   cols: 3", "camera_position_cart_m"),
        (
            r"(distortion_coefficients: !!opencv-matrix\n   rows: 1\n   cols: )5(\n   dt: d\n   data: \[ )[^,]+,[^,]+,",
            r"\g<1>3\g<2>",
            "distortion_coefficients",
        ),
        (
            r"(camera_matrix: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n   data: \[ )",
            r"\g<1>-",
            "camera_matrix",
        ),
    ],
)
def test_malformed_camera_files_name_the_key(tmp_path: Path, old: str, new: str, key: str) -> None:
    path = save_camera(_calibrated(), tmp_path / "camera.yaml")
    _rewrite(path, old, new)
    with pytest.raises(CalibrationError) as info:
        load_camera(path)
    assert info.value.key == key
    assert key in str(info.value)


def test_a_non_rotation_is_refused(tmp_path: Path) -> None:
    path = save_camera(_calibrated(), tmp_path / "camera.yaml")
    _rewrite(
        path,
        r"(rotation_cart_from_cam: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n)   data: \[[^\]]*\]",
        r"\g<1>   data: [ 0., -1.1, 0., 1.1, 0., 0., 0., 0., 1.1 ]",
    )
    with pytest.raises(CalibrationError, match="rotation") as info:
        load_camera(path)
    assert info.value.key == "rotation_cart_from_cam"


@pytest.mark.parametrize("content", ["", "just words\n", "camera_matrix: [1, 2\n  : : x\n"])
def test_unreadable_files_are_refused(tmp_path: Path, content: str) -> None:
    path = tmp_path / "bad.yaml"
    path.write_text(content)
    with pytest.raises(CalibrationError, match=r"bad\.yaml"):
        load_camera(path)


def test_missing_file_is_refused(tmp_path: Path) -> None:
    with pytest.raises(CalibrationError, match="no such camera file"):
        load_camera(tmp_path / "absent.yaml")


def test_ros_import_of_the_documented_example(tmp_path: Path) -> None:
    path = tmp_path / "ros.yaml"
    path.write_text(ROS_EXAMPLE)
    with pytest.warns(UncalibratedCameraWarning):
        model = import_ros_camera_info(path)
    assert model.image_size_wh == (640, 480)
    assert model.camera_matrix[0, 0] == pytest.approx(414.287922)
    assert model.camera_matrix[1, 2] == pytest.approx(230.875006)
    np.testing.assert_allclose(model.distortion, [-0.278237, 0.060377, 0.000190, 0.000068, 0.0])
    assert model.intrinsics_calibrated and not model.pose_calibrated
    assert model.height_m == pytest.approx(0.5)


def test_ros_export_import_round_trip_keeps_intrinsics(tmp_path: Path) -> None:
    model = _calibrated()
    path = export_ros_camera_info(model, tmp_path / "camera_info.yaml", camera_name="cart_cam")
    text = path.read_text()
    assert "distortion_model: plumb_bob" in text and "camera_name: cart_cam" in text
    assert "%YAML" not in text and "opencv-matrix" not in text
    back = import_ros_camera_info(path, pose_from=model)
    _assert_same(model, back)
    assert back.is_calibrated


def test_ros_rational_model_round_trip(tmp_path: Path) -> None:
    import dataclasses

    model = dataclasses.replace(
        _calibrated(), distortion=np.array([-0.2, 0.05, 0.001, 0.0, 0.01, 0.1, 0.02, 0.003])
    )
    path = export_ros_camera_info(model, tmp_path / "ci.yaml")
    assert "rational_polynomial" in path.read_text()
    np.testing.assert_allclose(import_ros_camera_info(path, pose_from=model).distortion, model.distortion)


@pytest.mark.parametrize(
    ("old", "new", "key"),
    [
        ("distortion_model: plumb_bob", "distortion_model: equidistant", "distortion_model"),
        ("  cols: 5\n", "  cols: 4\n", "distortion_coefficients"),
        ("image_width: 640", "image_width: 0", "image_width"),
        ("  data: [414.287922, 0.000000, ", "  data: [414.287922, ", "camera_matrix"),
    ],
)
def test_bad_ros_files_name_the_key(tmp_path: Path, old: str, new: str, key: str) -> None:
    path = tmp_path / "ros.yaml"
    path.write_text(ROS_EXAMPLE.replace(old, new, 1))
    with pytest.raises(CalibrationError) as info:
        import_ros_camera_info(path)
    assert info.value.key is not None and info.value.key.startswith(key)


def test_ros_export_refuses_thin_prism_models(tmp_path: Path) -> None:
    import dataclasses

    model = dataclasses.replace(_calibrated(), distortion=np.zeros(12))
    with pytest.raises(CalibrationError, match="5 \\(plumb_bob\\) or 8"):
        export_ros_camera_info(model, tmp_path / "ci.yaml")
