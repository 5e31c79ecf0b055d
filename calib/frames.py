"""Frames and axis conventions shared by the edge, the simulator and calibration.

Camera frame (OpenCV): x along image +u (right), y along image +v (down), z along the optical
axis, out of the lens. Pixel coordinates (u, v) have the centre of the top-left pixel at
(0, 0), so the image spans [-0.5, w - 0.5] x [-0.5, h - 0.5].

Cart frame (DESIGN.md): FRD — x forward, y right, z down, metres, origin at a configured
reference on the cart (e.g. the nozzle bar centre). The ground is the plane
z = ``ground_z_cart_m`` (positive when the origin is above the ground).

Default mount, a camera looking straight down (the paper, section III: "perpendicularly
facing the ground", 0.5 m):

    image up    (-v)  = cart forward (+x)
    image right (+u)  = cart right   (+y)
    optical axis      = cart down    (+z)

so the camera axes expressed in the cart frame are x_cam = +y_cart, y_cam = -x_cart,
z_cam = +z_cart (``ROTATION_CART_FROM_CAM_DOWN`` below). A ground point ahead of the camera
appears above the image centre; one to the right of the cart appears right of centre.
A mount turned about the optical axis is described by ``yaw_deg`` (positive turns image up
from cart forward towards cart right, a positive rotation about cart +z).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

# Columns: the camera's x, y, z axes expressed in the cart frame (default downward mount).
ROTATION_CART_FROM_CAM_DOWN: FloatArray = np.array(
    [
        [0.0, -1.0, 0.0],
        [1.0, 0.0, 0.0],
        [0.0, 0.0, 1.0],
    ]
)
ROTATION_CART_FROM_CAM_DOWN.setflags(write=False)


def rotation_about_axis(axis_xyz: FloatArray, angle_rad: float) -> FloatArray:
    """Rotation matrix [3, 3] of ``angle_rad`` about the unit vector ``axis_xyz`` (Rodrigues)."""
    axis = np.asarray(axis_xyz, dtype=np.float64)
    axis = axis / np.linalg.norm(axis)
    x, y, z = axis
    skew = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    return np.eye(3) + math.sin(angle_rad) * skew + (1.0 - math.cos(angle_rad)) * (skew @ skew)


def downward_mount_rotation(
    *, pitch_deg: float = 0.0, roll_deg: float = 0.0, yaw_deg: float = 0.0
) -> FloatArray:
    """Rotation cart <- camera for a downward camera tilted from the default mount.

    ``yaw_deg`` turns the camera about the cart's z axis (image up towards cart right),
    ``pitch_deg`` tips the optical axis forward (towards cart +x: positive pitch looks ahead),
    ``roll_deg`` tips it to the right (towards cart +y). Applied yaw, then pitch, then roll,
    to the default mount ``ROTATION_CART_FROM_CAM_DOWN``.
    """
    yaw = rotation_about_axis(np.array([0.0, 0.0, 1.0]), math.radians(yaw_deg))
    # Tipping the optical axis (+z) towards +x is a positive rotation about +y (right-handed).
    pitch = rotation_about_axis(np.array([0.0, 1.0, 0.0]), math.radians(pitch_deg))
    # Tipping it towards +y is a positive rotation about -x.
    roll = rotation_about_axis(np.array([-1.0, 0.0, 0.0]), math.radians(roll_deg))
    return roll @ pitch @ yaw @ ROTATION_CART_FROM_CAM_DOWN


def tilt_deg(rotation_cart_from_cam: FloatArray) -> float:
    """Angle in degrees between the optical axis and the cart's down axis (+z)."""
    optical_axis_cart = np.asarray(rotation_cart_from_cam, dtype=np.float64)[:, 2]
    cos_tilt = float(np.clip(optical_axis_cart[2] / np.linalg.norm(optical_axis_cart), -1.0, 1.0))
    return math.degrees(math.acos(cos_tilt))


def tilt_components_deg(rotation_cart_from_cam: FloatArray) -> tuple[float, float]:
    """(forward, right): how far the optical axis leans towards cart +x and +y, in degrees."""
    axis = np.asarray(rotation_cart_from_cam, dtype=np.float64)[:, 2]
    return (
        math.degrees(math.atan2(float(axis[0]), float(axis[2]))),
        math.degrees(math.atan2(float(axis[1]), float(axis[2]))),
    )


def yaw_of_mount_deg(rotation_cart_from_cam: FloatArray) -> float:
    """Heading of image up (-v) on the ground, degrees from cart forward towards cart right."""
    image_up_cart = -np.asarray(rotation_cart_from_cam, dtype=np.float64)[:, 1]
    return math.degrees(math.atan2(float(image_up_cart[1]), float(image_up_cart[0])))


def is_rotation(matrix: FloatArray, *, tol: float = 1e-6) -> bool:
    """True if ``matrix`` is a proper rotation [3, 3] (orthonormal, determinant +1)."""
    m = np.asarray(matrix, dtype=np.float64)
    if m.shape != (3, 3) or not np.all(np.isfinite(m)):
        return False
    return bool(np.allclose(m.T @ m, np.eye(3), atol=tol) and abs(np.linalg.det(m) - 1.0) < tol)
