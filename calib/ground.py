"""Extrinsics to the ground and to the cart: a board lying on the ground under the camera.

``observe_ground`` solves the board's pose (``cv2.solvePnPGeneric`` with ``SOLVEPNP_IPPE``, the
planar solver, then Levenberg-Marquardt refinement), which gives the ground plane in the camera
frame, hence the camera's height and tilt. ``camera_pose_in_cart`` combines that with the
camera's configured offset on the cart (x, y of the camera centre, the ground's z, and the
mount's yaw) into the pose in the cart frame (FRD, metres; ``calib.frames``).

The ground plane fixes height, roll and pitch; it cannot tell the heading of the camera about
the vertical. That comes from the configured mount (image up, projected on the ground, points
``yaw_deg`` from cart forward), or, with ``yaw_from_board``, from a board laid with its +x axis
along cart forward (use a ChArUco board: a chessboard's corner order can flip by 180°).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from datetime import UTC, datetime

import cv2
import numpy as np

from calib.boards import BoardDetection
from calib.errors import CalibrationError
from calib.frames import downward_mount_rotation
from calib.model import CameraModel, FloatArray


@dataclass(frozen=True, kw_only=True, eq=False)
class GroundObservation:
    """The ground plane seen from the camera.

    ``rotation_cam_from_board`` and ``board_origin_cam_m`` are the board pose (board -> camera);
    ``ground_normal_cam`` [3] is the unit normal pointing from the camera towards the ground;
    ``height_m`` is the camera centre's distance to the ground (board thickness included);
    ``reprojection_rms_px`` is the board's reprojection error at the solved pose.
    """

    rotation_cam_from_board: FloatArray
    board_origin_cam_m: FloatArray
    ground_normal_cam: FloatArray
    height_m: float
    reprojection_rms_px: float

    @property
    def tilt_deg(self) -> float:
        """Angle between the optical axis and the ground normal, degrees."""
        return math.degrees(math.acos(float(np.clip(self.ground_normal_cam[2], -1.0, 1.0))))


def observe_ground(
    detection: BoardDetection, model: CameraModel, *, board_thickness_m: float = 0.0
) -> GroundObservation:
    """Solve the pose of a board lying on the ground, with ``model``'s intrinsics."""
    if detection.count < 4:
        raise CalibrationError(f"ground: need at least 4 board points, got {detection.count}", key="board")
    if board_thickness_m < 0:
        raise CalibrationError(
            f"board thickness: must be >= 0, got {board_thickness_m}", key="board_thickness_m"
        )
    obj = detection.object_points_m.astype(np.float64).reshape(-1, 1, 3)
    img = detection.image_points_px.astype(np.float64).reshape(-1, 1, 2)
    k, dist = model.camera_matrix, model.distortion
    n_solutions, rvecs, tvecs, errors = cv2.solvePnPGeneric(obj, img, k, dist, flags=cv2.SOLVEPNP_IPPE)
    if n_solutions < 1:
        raise CalibrationError(
            "ground: solvePnP (IPPE) found no board pose; is the board flat and fully seen?"
        )
    best = int(np.argmin(np.asarray(errors).ravel()))
    rvec, tvec = cv2.solvePnPRefineLM(obj, img, k, dist, rvecs[best].copy(), tvecs[best].copy())
    rotation, _ = cv2.Rodrigues(rvec)
    origin = tvec.ravel()
    projected, _ = cv2.projectPoints(obj, rvec, tvec, k, dist)
    rms = float(np.sqrt(np.mean(np.sum((projected.reshape(-1, 2) - img.reshape(-1, 2)) ** 2, axis=1))))
    normal = rotation[:, 2].copy()
    if float(normal @ origin) < 0:
        normal = -normal
    distance = float(normal @ origin)
    if distance <= 0:
        raise CalibrationError("ground: the board plane passes through the camera; the pose is degenerate")
    return GroundObservation(
        rotation_cam_from_board=np.asarray(rotation, dtype=np.float64),
        board_origin_cam_m=np.asarray(origin, dtype=np.float64),
        ground_normal_cam=np.asarray(normal, dtype=np.float64),
        height_m=distance + board_thickness_m,
        reprojection_rms_px=rms,
    )


def camera_pose_in_cart(
    observation: GroundObservation,
    *,
    camera_xy_cart_m: tuple[float, float] = (0.0, 0.0),
    ground_z_cart_m: float = 0.0,
    yaw_deg: float = 0.0,
    yaw_from_board: bool = False,
) -> tuple[FloatArray, FloatArray]:
    """(rotation_cart_from_cam [3, 3], camera_position_cart_m [3]) from the ground and the mount.

    Cart z (down) is the ground normal; cart x (forward) is image up turned by ``yaw_deg``
    (or the board's +x axis with ``yaw_from_board``), projected onto the ground.
    """
    z_cam = observation.ground_normal_cam / np.linalg.norm(observation.ground_normal_cam)
    if yaw_from_board:
        forward_cam = observation.rotation_cam_from_board[:, 0]
    else:
        forward_cam = downward_mount_rotation(yaw_deg=yaw_deg).T @ np.array([1.0, 0.0, 0.0])
    x_cam = forward_cam - (forward_cam @ z_cam) * z_cam
    norm = float(np.linalg.norm(x_cam))
    if norm < 1e-6:
        raise CalibrationError(
            "ground: the forward direction is perpendicular to the ground; check yaw settings"
        )
    x_cam /= norm
    y_cam = np.cross(z_cam, x_cam)
    rotation_cam_from_cart = np.column_stack([x_cam, y_cam, z_cam])
    position = np.array([camera_xy_cart_m[0], camera_xy_cart_m[1], ground_z_cart_m - observation.height_m])
    return rotation_cam_from_cart.T, position


def calibrate_ground(
    detection: BoardDetection,
    model: CameraModel,
    *,
    camera_xy_cart_m: tuple[float, float] = (0.0, 0.0),
    ground_z_cart_m: float = 0.0,
    yaw_deg: float = 0.0,
    yaw_from_board: bool = False,
    board_thickness_m: float = 0.0,
) -> tuple[CameraModel, GroundObservation]:
    """``model`` with its pose measured from a board on the ground, and the observation."""
    observation = observe_ground(detection, model, board_thickness_m=board_thickness_m)
    rotation, position = camera_pose_in_cart(
        observation,
        camera_xy_cart_m=camera_xy_cart_m,
        ground_z_cart_m=ground_z_cart_m,
        yaw_deg=yaw_deg,
        yaw_from_board=yaw_from_board,
    )
    updated = model.with_pose(
        rotation_cart_from_cam=rotation,
        camera_position_cart_m=position,
        ground_z_cart_m=ground_z_cart_m,
        pose_calibrated=True,
    )
    # The file's date is that of its latest calibration step.
    updated = dataclasses.replace(updated, calibrated_at=datetime.now(UTC).isoformat(timespec="seconds"))
    return updated, observation
