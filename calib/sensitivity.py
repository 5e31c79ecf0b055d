"""How far a spray target lands from the plant when the pose is wrong: why to calibrate.

The assumed model maps pixels to the ground; the true camera differs by a tilt or a height
error. For pixels on a grid over the image, the error is the distance between where the plant
really is (true model) and where the assumed model puts it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from calib.frames import rotation_about_axis
from calib.model import CameraModel, FloatArray


@dataclass(frozen=True, kw_only=True)
class GroundErrorMm:
    """Ground-position error in millimetres: at the image centre, mean and max over the image."""

    what: str
    centre_mm: float
    mean_mm: float
    max_mm: float

    def line(self) -> str:
        return f"{self.what}: centre {self.centre_mm:.1f} mm, mean {self.mean_mm:.1f} mm, max {self.max_mm:.1f} mm"


def image_grid_px(model: CameraModel, n: int = 21) -> FloatArray:
    """An n x n grid of pixels [n * n, 2] from corner to corner of the image."""
    w, h = model.image_size_wh
    u, v = np.meshgrid(np.linspace(-0.5, w - 0.5, n), np.linspace(-0.5, h - 0.5, n))
    return np.stack([u.ravel(), v.ravel()], axis=1)


def ground_error(assumed: CameraModel, true: CameraModel, what: str, *, n: int = 21) -> GroundErrorMm:
    """Error of ``assumed`` against ``true`` over an image grid and at the centre."""
    grid = np.vstack([assumed.image_centre_px()[None, :], image_grid_px(assumed, n)])
    err_m = np.linalg.norm(assumed.pixel_to_ground(grid) - true.pixel_to_ground(grid), axis=1)
    return GroundErrorMm(
        what=what,
        centre_mm=float(err_m[0] * 1000),
        mean_mm=float(np.mean(err_m[1:]) * 1000),
        max_mm=float(np.max(err_m[1:]) * 1000),
    )


def tilted(model: CameraModel, *, forward_deg: float = 0.0, right_deg: float = 0.0) -> CameraModel:
    """``model`` with its optical axis leaned further towards cart +x / +y (about its centre)."""
    lean = rotation_about_axis(np.array([-1.0, 0.0, 0.0]), math.radians(right_deg)) @ rotation_about_axis(
        np.array([0.0, 1.0, 0.0]), math.radians(forward_deg)
    )
    return model.with_pose(
        rotation_cart_from_cam=lean @ model.rotation_cart_from_cam,
        camera_position_cart_m=model.camera_position_cart_m,
        ground_z_cart_m=model.ground_z_cart_m,
        pose_calibrated=model.pose_calibrated,
    )


def raised(model: CameraModel, height_error_m: float) -> CameraModel:
    """``model`` with its camera ``height_error_m`` higher above the ground."""
    position = np.array(model.camera_position_cart_m)
    position[2] -= height_error_m
    return model.with_pose(
        rotation_cart_from_cam=model.rotation_cart_from_cam,
        camera_position_cart_m=position,
        ground_z_cart_m=model.ground_z_cart_m,
        pose_calibrated=model.pose_calibrated,
    )


def uncalibrated_pose_errors(
    model: CameraModel, *, tilt_deg: float = 1.0, height_error_m: float = 0.01, n: int = 21
) -> list[GroundErrorMm]:
    """Errors if the true camera is tilted by ``tilt_deg`` (forward, then right) or sits
    ``height_error_m`` higher (and lower) than ``model`` assumes."""
    return [
        ground_error(model, tilted(model, forward_deg=tilt_deg), f"tilt {tilt_deg:g}° forward", n=n),
        ground_error(model, tilted(model, right_deg=tilt_deg), f"tilt {tilt_deg:g}° right", n=n),
        ground_error(model, raised(model, height_error_m), f"camera {height_error_m * 100:g} cm higher", n=n),
        ground_error(model, raised(model, -height_error_m), f"camera {height_error_m * 100:g} cm lower", n=n),
    ]
