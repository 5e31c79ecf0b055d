"""Synthetic views of a planar texture (a board, a patch of ground) through a known camera.

Every output pixel is undistorted, back-projected and intersected with the plane, then the
texture is sampled there (``cv2.remap``), with ``supersample`` x ``supersample`` samples per
pixel averaged. Used by the tests to check that calibration recovers a known K, distortion and
pose, and usable by a simulator that needs a ground strip seen through a real lens.
"""

from __future__ import annotations

import cv2
import numpy as np
from numpy.typing import NDArray

from calib.boards import CharucoSpec, ChessboardSpec
from calib.model import FloatArray

GrayImage = NDArray[np.uint8]

_CRITERIA = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 50, 1e-6)


def chessboard_texture(
    spec: ChessboardSpec, *, px_per_square: int = 40, margin_squares: float = 1.0
) -> tuple[GrayImage, float, tuple[float, float]]:
    """(texture, metres per texture pixel, plane (x, y) of the texture's top-left edge).

    The board frame is that of ``spec.object_points_m``: origin at the first inner corner.
    The top-left square is black, the margin white.
    """
    cols, rows = spec.inner_corners_wh
    margin_px = int(round(margin_squares * px_per_square))
    board_w, board_h = (cols + 1) * px_per_square, (rows + 1) * px_per_square
    texture = np.full((board_h + 2 * margin_px, board_w + 2 * margin_px), 255, np.uint8)
    iy, ix = np.mgrid[0:board_h, 0:board_w] // px_per_square
    texture[margin_px : margin_px + board_h, margin_px : margin_px + board_w] = np.where(
        (ix + iy) % 2 == 0, 0, 255
    )
    m_per_px = spec.square_m / px_per_square
    origin = -(spec.square_m + margin_px * m_per_px)
    return texture, m_per_px, (origin, origin)


def charuco_texture(
    spec: CharucoSpec, *, px_per_square: int = 60, margin_squares: float = 0.5
) -> tuple[GrayImage, float, tuple[float, float]]:
    """As ``chessboard_texture`` for a ChArUco board (board frame origin at the board's corner)."""
    sw, sh = spec.squares_wh
    image = spec.board().generateImage((sw * px_per_square, sh * px_per_square), marginSize=0, borderBits=1)
    margin_px = int(round(margin_squares * px_per_square))
    texture = np.asarray(
        cv2.copyMakeBorder(image, margin_px, margin_px, margin_px, margin_px, cv2.BORDER_CONSTANT, value=255),
        dtype=np.uint8,
    )
    m_per_px = spec.square_m / px_per_square
    origin = -margin_px * m_per_px
    return texture, m_per_px, (origin, origin)


def look_at(
    camera_position_m: FloatArray, target_m: FloatArray, image_down_hint: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """(rotation_cam_from_world, world_origin_cam_m) of a camera at ``camera_position_m``
    looking at ``target_m``, its image-down axis as close as possible to ``image_down_hint``."""
    cam = np.asarray(camera_position_m, dtype=np.float64)
    z = np.asarray(target_m, dtype=np.float64) - cam
    z /= np.linalg.norm(z)
    hint = np.asarray(image_down_hint, dtype=np.float64)
    y = hint - (hint @ z) * z
    y /= np.linalg.norm(y)
    x = np.cross(y, z)
    rotation_cam_from_world = np.vstack([x, y, z])
    return rotation_cam_from_world, -rotation_cam_from_world @ cam


def render_plane_view(
    *,
    texture: GrayImage,
    texture_m_per_px: float,
    texture_origin_m: tuple[float, float],
    camera_matrix: FloatArray,
    distortion: FloatArray,
    rotation_cam_from_plane: FloatArray,
    plane_origin_cam_m: FloatArray,
    image_size_wh: tuple[int, int],
    background: int = 128,
    supersample: int = 2,
) -> GrayImage:
    """The plane z = 0 (its frame given by the pose), textured, seen by the camera: uint8 [h, w]."""
    w, h = image_size_wh
    ss = max(1, int(supersample))
    offsets = (np.arange(ss) + 0.5) / ss - 0.5
    us = (np.arange(w)[:, None] + offsets[None, :]).ravel()
    vs = (np.arange(h)[:, None] + offsets[None, :]).ravel()
    grid_u, grid_v = np.meshgrid(us, vs)
    uv = np.stack([grid_u.ravel(), grid_v.ravel()], axis=1)
    xy = cv2.undistortPoints(
        uv.reshape(-1, 1, 2),
        np.asarray(camera_matrix, np.float64),
        np.asarray(distortion, np.float64),
        criteria=_CRITERIA,
    ).reshape(-1, 2)
    rays = np.column_stack([xy, np.ones(len(xy))])
    rot = np.asarray(rotation_cam_from_plane, dtype=np.float64)
    origin = np.asarray(plane_origin_cam_m, dtype=np.float64).ravel()
    normal = rot[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        scale = float(normal @ origin) / (rays @ normal)
    points_cam = scale[:, None] * rays
    points_plane = (points_cam - origin) @ rot
    map_x = (points_plane[:, 0] - texture_origin_m[0]) / texture_m_per_px - 0.5
    map_y = (points_plane[:, 1] - texture_origin_m[1]) / texture_m_per_px - 0.5
    invalid = ~(scale > 0) | ~np.isfinite(map_x) | ~np.isfinite(map_y)
    map_x[invalid] = -1e6
    map_y[invalid] = -1e6
    shape = (h * ss, w * ss)
    hi = cv2.remap(
        texture,
        map_x.reshape(shape).astype(np.float32),
        map_y.reshape(shape).astype(np.float32),
        cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_CONSTANT,
        borderValue=background,
    )
    if ss > 1:
        hi = cv2.resize(hi, (w, h), interpolation=cv2.INTER_AREA)
    return np.asarray(hi, dtype=np.uint8)
