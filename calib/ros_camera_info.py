"""ROS ``camera_info`` YAML import and export (the format of camera_calibration_parsers).

camera_info holds the intrinsics only (K, D, R, P, size, distortion model); the pose in the
cart frame is not part of it. Import reads with ``cv2.FileStorage`` (it parses this plain YAML);
export writes the text directly, because FileStorage's ``%YAML`` header and ``!!opencv-matrix``
tags are not what ROS tools expect.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import cv2
import numpy as np

from calib.camera_file import open_file_storage, read_int, read_string
from calib.errors import CalibrationError
from calib.model import NOMINAL_HEIGHT_M, CameraModel, FloatArray, default_camera, warn_if_uncalibrated

ROS_MODEL_FOR_LENGTH = {5: "plumb_bob", 8: "rational_polynomial"}
LENGTHS_FOR_ROS_MODEL = {"plumb_bob": (5,), "rational_polynomial": (8,)}


def _ros_matrix(fs: cv2.FileStorage, key: str, shape: tuple[int, int], path: Path) -> FloatArray:
    node = fs.getNode(key)
    if node.empty() or node.isNone() or not node.isMap():
        raise CalibrationError(f"{path}: key {key!r} is missing or not a {{rows, cols, data}} map", key=key)
    data = node.getNode("data")
    if data.empty() or not data.isSeq():
        raise CalibrationError(f"{path}: key {key!r}.data must be a list of numbers", key=f"{key}.data")
    values = []
    for i in range(data.size()):
        item = data.at(i)
        if not (item.isReal() or item.isInt()):
            raise CalibrationError(f"{path}: key {key!r}.data[{i}] is not a number", key=f"{key}.data")
        values.append(float(item.real()))
    rows = read_int_in(node, "rows", key, path)
    cols = read_int_in(node, "cols", key, path)
    if rows * cols != len(values):
        raise CalibrationError(
            f"{path}: key {key!r} says {rows}x{cols} but holds {len(values)} values", key=key
        )
    matrix = np.array(values, dtype=np.float64).reshape(rows, cols)
    if any(want not in (-1, got) for want, got in zip(shape, matrix.shape, strict=True)):
        raise CalibrationError(
            f"{path}: key {key!r} must be {shape[0]}x{shape[1]}, got {matrix.shape}", key=key
        )
    if not np.all(np.isfinite(matrix)):
        raise CalibrationError(f"{path}: key {key!r} holds non-finite values", key=key)
    return matrix


def read_int_in(node: cv2.FileNode, sub: str, key: str, path: Path) -> int:
    """``node[sub]`` as a positive int."""
    item = node.getNode(sub)
    if item.empty() or not item.isInt() or int(item.real()) < 1:
        raise CalibrationError(f"{path}: key {key!r}.{sub} must be a positive integer", key=f"{key}.{sub}")
    return int(item.real())


def import_ros_camera_info(
    path: str | Path, *, pose_from: CameraModel | None = None, height_m: float = NOMINAL_HEIGHT_M
) -> CameraModel:
    """A ``CameraModel`` with the intrinsics of a ROS camera_info YAML file.

    The pose comes from ``pose_from`` (e.g. an existing camera file) when given, else the
    nominal downward mount at ``height_m`` (then the model warns that its pose is uncalibrated).
    """
    path = Path(path)
    fs = open_file_storage(path)
    try:
        width = read_int(fs, "image_width", path, minimum=1)
        height = read_int(fs, "image_height", path, minimum=1)
        k = _ros_matrix(fs, "camera_matrix", (3, 3), path)
        model_name = read_string(fs, "distortion_model", path, required=True)
        dist = _ros_matrix(fs, "distortion_coefficients", (1, -1), path).ravel()
    finally:
        fs.release()
    if model_name not in LENGTHS_FOR_ROS_MODEL:
        raise CalibrationError(
            f"{path}: key 'distortion_model' is {model_name!r}; only plumb_bob and rational_polynomial "
            "are supported (a fisheye/equidistant lens needs another model)",
            key="distortion_model",
        )
    if dist.size not in LENGTHS_FOR_ROS_MODEL[model_name]:
        raise CalibrationError(
            f"{path}: key 'distortion_coefficients' has {dist.size} values, {model_name} needs "
            f"{LENGTHS_FOR_ROS_MODEL[model_name][0]}",
            key="distortion_coefficients",
        )
    if pose_from is not None:
        base = pose_from
    else:
        # The nominal pose; the intrinsics below replace the nominal lens.
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            base = default_camera((width, height), height_m)
    try:
        model = CameraModel(
            camera_matrix=k,
            distortion=dist,
            image_size_wh=(width, height),
            rotation_cart_from_cam=base.rotation_cart_from_cam,
            camera_position_cart_m=base.camera_position_cart_m,
            ground_z_cart_m=base.ground_z_cart_m,
            intrinsics_calibrated=True,
            pose_calibrated=base.pose_calibrated,
        )
    except CalibrationError as exc:
        raise CalibrationError(f"{path}: {exc}", key=exc.key) from exc
    warn_if_uncalibrated(model, source=str(path))
    return model


def _yaml_matrix(name: str, matrix: FloatArray) -> str:
    rows, cols = matrix.shape
    data = ", ".join(repr(float(v)) for v in matrix.ravel())
    return f"{name}:\n  rows: {rows}\n  cols: {cols}\n  data: [{data}]\n"


def export_ros_camera_info(
    model: CameraModel, path: str | Path, *, camera_name: str = "nutsedge_camera"
) -> Path:
    """Write the intrinsics of ``model`` as a ROS camera_info YAML (monocular: R = I, P = [K | 0])."""
    path = Path(path)
    dist = np.asarray(model.distortion, dtype=np.float64).ravel()
    if dist.size == 4:
        dist = np.append(dist, 0.0)
    if dist.size not in ROS_MODEL_FOR_LENGTH:
        raise CalibrationError(
            f"distortion has {dist.size} coefficients; ROS camera_info carries 5 (plumb_bob) or 8 "
            "(rational_polynomial). Recalibrate without the thin-prism/tilted terms.",
            key="distortion_coefficients",
        )
    if not camera_name.replace("_", "").isalnum():
        raise CalibrationError(
            f"camera_name: use letters, digits and '_', got {camera_name!r}", key="camera_name"
        )
    k = np.asarray(model.camera_matrix, dtype=np.float64)
    text = (
        f"image_width: {model.image_size_wh[0]}\n"
        f"image_height: {model.image_size_wh[1]}\n"
        f"camera_name: {camera_name}\n"
        + _yaml_matrix("camera_matrix", k)
        + f"distortion_model: {ROS_MODEL_FOR_LENGTH[dist.size]}\n"
        + _yaml_matrix("distortion_coefficients", dist.reshape(1, -1))
        + _yaml_matrix("rectification_matrix", np.eye(3))
        + _yaml_matrix("projection_matrix", np.hstack([k, np.zeros((3, 1))]))
    )
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return path
