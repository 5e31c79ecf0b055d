"""Camera files: OpenCV FileStorage YAML (read and written with ``cv2.FileStorage``).

Keys (``FORMAT_ID`` = ``nutsedge-camera/1``)::

    format                  "nutsedge-camera/1"
    image_width, image_height   int, pixels the intrinsics refer to
    camera_matrix           !!opencv-matrix 3x3, pixels
    distortion_coefficients !!opencv-matrix 1xN, N in 4, 5, 8, 12, 14 (OpenCV order)
    rotation_cart_from_cam  !!opencv-matrix 3x3, camera axes -> cart FRD axes
    camera_position_cart_m  !!opencv-matrix 3x1, camera centre in the cart frame, metres
    ground_z_cart_m         real, the ground plane z in the cart frame, metres
    intrinsics_calibrated   int 0/1
    pose_calibrated         int 0/1
    rms_reprojection_px     real, optional (intrinsics calibration RMS)
    calibrated_at           string, ISO 8601 UTC, optional

Malformed files are refused with a ``CalibrationError`` naming the key at fault.
"""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np

from calib.errors import CalibrationError
from calib.frames import tilt_components_deg
from calib.model import CameraModel, FloatArray, warn_if_uncalibrated

FORMAT_ID = "nutsedge-camera/1"


def open_file_storage(path: Path) -> cv2.FileStorage:
    """Open ``path`` for reading with ``cv2.FileStorage``; ``CalibrationError`` if unreadable."""
    if not path.is_file():
        raise CalibrationError(f"{path}: no such camera file")
    try:
        fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    except (cv2.error, SystemError) as exc:  # the binding wraps cv2.error in SystemError
        cause = exc.__cause__ if exc.__cause__ is not None else exc
        detail = str(cause).strip().splitlines()[-1] if str(cause).strip() else type(cause).__name__
        raise CalibrationError(f"{path}: not a readable YAML/FileStorage file ({detail})") from exc
    if not fs.isOpened() or not fs.root().isMap():
        raise CalibrationError(f"{path}: not a YAML mapping of camera keys")
    return fs


def _node(fs: cv2.FileStorage, key: str, path: Path) -> cv2.FileNode:
    node = fs.getNode(key)
    if node.empty() or node.isNone():
        raise CalibrationError(f"{path}: key {key!r} is missing", key=key)
    return node


def read_matrix(fs: cv2.FileStorage, key: str, shape: tuple[int, int], path: Path) -> FloatArray:
    """An ``!!opencv-matrix`` of exactly ``shape`` (a dimension of -1 accepts any length)."""
    node = _node(fs, key, path)
    if not node.isMap():
        raise CalibrationError(f"{path}: key {key!r} must be an !!opencv-matrix", key=key)
    try:
        mat = node.mat()
    except cv2.error as exc:
        raise CalibrationError(f"{path}: key {key!r} is not a readable matrix ({exc})", key=key) from exc
    if mat is None:
        raise CalibrationError(f"{path}: key {key!r} is not a readable matrix", key=key)
    mat = np.asarray(mat, dtype=np.float64)
    if mat.ndim == 1:
        mat = mat.reshape(-1, 1)
    ok = mat.ndim == 2 and all(want in (-1, got) for want, got in zip(shape, mat.shape, strict=True))
    if not ok:
        raise CalibrationError(f"{path}: key {key!r} must be {shape[0]}x{shape[1]}, got {mat.shape}", key=key)
    if not np.all(np.isfinite(mat)):
        raise CalibrationError(f"{path}: key {key!r} holds non-finite values", key=key)
    return np.asarray(mat, dtype=np.float64)


def read_real(fs: cv2.FileStorage, key: str, path: Path, *, required: bool = True) -> float | None:
    """A real or integer scalar."""
    node = fs.getNode(key)
    if node.empty() or node.isNone():
        if required:
            raise CalibrationError(f"{path}: key {key!r} is missing", key=key)
        return None
    if not (node.isReal() or node.isInt()):
        raise CalibrationError(f"{path}: key {key!r} must be a number", key=key)
    value = float(node.real())
    if not math.isfinite(value):
        raise CalibrationError(f"{path}: key {key!r} must be finite, got {value}", key=key)
    return value


def read_int(fs: cv2.FileStorage, key: str, path: Path, *, minimum: int) -> int:
    """An integer scalar >= ``minimum``."""
    node = _node(fs, key, path)
    if not node.isInt():
        raise CalibrationError(f"{path}: key {key!r} must be an integer", key=key)
    value = int(node.real())
    if value < minimum:
        raise CalibrationError(f"{path}: key {key!r} must be >= {minimum}, got {value}", key=key)
    return value


def read_string(fs: cv2.FileStorage, key: str, path: Path, *, required: bool) -> str:
    """A string scalar ('' when optional and absent)."""
    node = fs.getNode(key)
    if node.empty() or node.isNone():
        if required:
            raise CalibrationError(f"{path}: key {key!r} is missing", key=key)
        return ""
    if not node.isString():
        raise CalibrationError(f"{path}: key {key!r} must be a string", key=key)
    return str(node.string())


def load_camera(path: str | Path, *, image_size_wh: tuple[int, int] | None = None) -> CameraModel:
    """Read a camera file; rescale it to ``image_size_wh`` when given (same aspect only).

    Warns (``UncalibratedCameraWarning``) when the file's intrinsics or pose are nominal.
    """
    path = Path(path)
    fs = open_file_storage(path)
    try:
        fmt = read_string(fs, "format", path, required=True)
        if fmt != FORMAT_ID:
            raise CalibrationError(
                f"{path}: key 'format' is {fmt!r}, expected {FORMAT_ID!r} (a ROS camera_info file? "
                "use `nutsedge calib convert`)",
                key="format",
            )
        width = read_int(fs, "image_width", path, minimum=1)
        height = read_int(fs, "image_height", path, minimum=1)
        k = read_matrix(fs, "camera_matrix", (3, 3), path)
        dist = read_matrix(fs, "distortion_coefficients", (-1, -1), path).ravel()
        rot = read_matrix(fs, "rotation_cart_from_cam", (3, 3), path)
        pos = read_matrix(fs, "camera_position_cart_m", (3, 1), path).ravel()
        ground_z = read_real(fs, "ground_z_cart_m", path)
        intr_ok = read_int(fs, "intrinsics_calibrated", path, minimum=0)
        pose_ok = read_int(fs, "pose_calibrated", path, minimum=0)
        rms = read_real(fs, "rms_reprojection_px", path, required=False)
        date = read_string(fs, "calibrated_at", path, required=False)
    finally:
        fs.release()
    assert ground_z is not None  # required=True above
    try:
        model = CameraModel(
            camera_matrix=k,
            distortion=dist,
            image_size_wh=(width, height),
            rotation_cart_from_cam=rot,
            camera_position_cart_m=pos,
            ground_z_cart_m=ground_z,
            intrinsics_calibrated=bool(intr_ok),
            pose_calibrated=bool(pose_ok),
            rms_reprojection_px=rms,
            calibrated_at=date,
        )
    except CalibrationError as exc:
        raise CalibrationError(f"{path}: {exc}", key=exc.key) from exc
    warn_if_uncalibrated(model, source=str(path))
    if image_size_wh is not None:
        model = model.rescaled(image_size_wh)
    return model


def save_camera(model: CameraModel, path: str | Path) -> Path:
    """Write ``model`` as a FileStorage YAML camera file; returns the path written."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    if not fs.isOpened():
        raise CalibrationError(f"{path}: cannot be written")
    try:
        fwd, right = tilt_components_deg(model.rotation_cart_from_cam)
        fs.writeComment("nutsedge camera model; cart frame FRD (x forward, y right, z down), metres")
        fs.writeComment(
            f"camera height above ground {model.height_m:.4f} m, tilt {model.tilt_deg:.3f} deg "
            f"(forward {fwd:.3f}, right {right:.3f})"
        )
        fs.write("format", FORMAT_ID)
        fs.write("image_width", int(model.image_size_wh[0]))
        fs.write("image_height", int(model.image_size_wh[1]))
        fs.write("camera_matrix", np.asarray(model.camera_matrix, dtype=np.float64))
        fs.write("distortion_coefficients", np.asarray(model.distortion, dtype=np.float64).reshape(1, -1))
        fs.write("rotation_cart_from_cam", np.asarray(model.rotation_cart_from_cam, dtype=np.float64))
        fs.write(
            "camera_position_cart_m", np.asarray(model.camera_position_cart_m, dtype=np.float64).reshape(3, 1)
        )
        fs.write("ground_z_cart_m", float(model.ground_z_cart_m))
        fs.write("intrinsics_calibrated", int(model.intrinsics_calibrated))
        fs.write("pose_calibrated", int(model.pose_calibrated))
        if model.rms_reprojection_px is not None:
            fs.write("rms_reprojection_px", float(model.rms_reprojection_px))
        if model.calibrated_at:
            fs.write("calibrated_at", model.calibrated_at)
    finally:
        fs.release()
    return path
