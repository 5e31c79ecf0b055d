"""Synthetic calibration data drawn in code: known K, distortion and poses, rendered views.

A plainly named module (not conftest) so that test files import it unambiguously."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from calib.boards import BoardDetection, BoardSpec, ChessboardSpec
from calib.frames import downward_mount_rotation
from calib.model import CameraModel
from calib.render import charuco_texture, chessboard_texture, look_at, render_plane_view

SHARED = Path(__file__).resolve().parents[2].parent / "shared"
CHESSBOARD_PHOTOS = SHARED / "data" / "calib-chessboard-9x6"

IMAGE_SIZE_WH = (640, 480)
# A lens with clear barrel distortion, slightly non-square pixels and an off-centre principal point.
TRUE_K = np.array([[600.0, 0.0, 322.0], [0.0, 605.0, 238.0], [0.0, 0.0, 1.0]])
TRUE_DIST = np.array([-0.20, 0.08, 0.001, -0.0005, -0.01])

cv2.setNumThreads(1)


@dataclass(frozen=True)
class SyntheticViews:
    board: BoardSpec
    images: dict[str, np.ndarray]


def _texture(board: BoardSpec) -> tuple[np.ndarray, float, tuple[float, float]]:
    if isinstance(board, ChessboardSpec):
        return chessboard_texture(board)
    return charuco_texture(board)


def _board_centre(board: BoardSpec) -> np.ndarray:
    if isinstance(board, ChessboardSpec):
        cols, rows = board.inner_corners_wh
        return np.array([(cols - 1) / 2 * board.square_m, (rows - 1) / 2 * board.square_m, 0.0])
    sw, sh = board.squares_wh
    return np.array([sw / 2 * board.square_m, sh / 2 * board.square_m, 0.0])


def render_calibration_views(
    board: BoardSpec,
    count: int,
    seed: int,
    *,
    distance_m: tuple[float, float] = (0.38, 0.55),
    target_offset_m: float = 0.04,
    noise: float = 2.0,
) -> SyntheticViews:
    """``count`` views of ``board`` from random tilts (10-40°), headings and distances."""
    texture, m_per_px, origin = _texture(board)
    rng = np.random.default_rng(seed)
    centre = _board_centre(board)
    images = {}
    for i in range(count):
        tilt = math.radians(rng.uniform(10, 40))
        azimuth = rng.uniform(0, 2 * math.pi)
        distance = rng.uniform(*distance_m)
        cam = centre + distance * np.array(
            [math.sin(tilt) * math.cos(azimuth), math.sin(tilt) * math.sin(azimuth), -math.cos(tilt)]
        )
        offset = rng.uniform(-target_offset_m, target_offset_m, 2)
        target = centre + np.array([offset[0], offset[1], 0.0])
        roll = rng.uniform(-0.5, 0.5)
        rotation, origin_cam = look_at(cam, target, np.array([math.sin(roll), math.cos(roll), 0.0]))
        image = render_plane_view(
            texture=texture,
            texture_m_per_px=m_per_px,
            texture_origin_m=origin,
            camera_matrix=TRUE_K,
            distortion=TRUE_DIST,
            rotation_cam_from_plane=rotation,
            plane_origin_cam_m=origin_cam,
            image_size_wh=IMAGE_SIZE_WH,
        )
        noisy = np.clip(image + rng.normal(0.0, noise, image.shape), 0, 255).astype(np.uint8)
        images[f"view{i:02d}"] = noisy
    return SyntheticViews(board=board, images=images)


def true_camera(*, height_m: float, pitch_deg: float, roll_deg: float, yaw_deg: float = 0.0) -> CameraModel:
    """The "real" mount of the ground tests: camera above the cart origin's ground point."""
    return CameraModel(
        camera_matrix=TRUE_K,
        distortion=TRUE_DIST,
        image_size_wh=IMAGE_SIZE_WH,
        rotation_cart_from_cam=downward_mount_rotation(
            pitch_deg=pitch_deg, roll_deg=roll_deg, yaw_deg=yaw_deg
        ),
        camera_position_cart_m=np.array([0.12, -0.05, 0.2 - height_m]),
        ground_z_cart_m=0.2,
        intrinsics_calibrated=True,
        pose_calibrated=True,
    )


def render_ground_view(camera: CameraModel, board: BoardSpec, seed: int = 3) -> np.ndarray:
    """``board`` lying on the ground under ``camera``, axes along cart x and y, centred in view."""
    texture, m_per_px, origin = _texture(board)
    # Board frame: x = cart x, y = cart y, z = cart z (down, into the ground); centred under the camera.
    centre_ground = camera.pixel_to_ground(camera.image_centre_px()[None, :])[0]
    board_origin_cart = np.array([*(centre_ground - _board_centre(board)[:2]), camera.ground_z_cart_m])
    rotation_cam_from_cart = camera.rotation_cart_from_cam.T
    origin_cam = rotation_cam_from_cart @ (board_origin_cart - camera.camera_position_cart_m)
    image = render_plane_view(
        texture=texture,
        texture_m_per_px=m_per_px,
        texture_origin_m=origin,
        camera_matrix=camera.camera_matrix,
        distortion=camera.distortion,
        rotation_cam_from_plane=rotation_cam_from_cart,
        plane_origin_cam_m=origin_cam,
        image_size_wh=camera.image_size_wh,
    )
    rng = np.random.default_rng(seed)
    return np.clip(image + rng.normal(0.0, 2.0, image.shape), 0, 255).astype(np.uint8)


def detect_all(views: SyntheticViews) -> dict[str, BoardDetection]:
    found = {}
    for name, image in views.images.items():
        detection = views.board.detect(image)
        if detection is not None:
            found[name] = detection
    return found
