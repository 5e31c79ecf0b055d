"""The camera model the edge and the simulator use: pixel (u, v) <-> ground (x, y) in the cart frame.

A pinhole camera with OpenCV's distortion model (4, 5, 8, 12 or 14 coefficients) and a pose in
the cart frame (FRD, metres; axis conventions in ``calib.frames``). The ground is the plane
z = ``ground_z_cart_m``. The paper's camera looks straight down from 0.5 m (section III);
``default_camera`` builds that nominal model, and warns loudly that it is uncalibrated.

All the maths are vectorised over N points and accept N = 0.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import warnings
from dataclasses import dataclass, field

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from calib.errors import CalibrationError
from calib.frames import (
    ROTATION_CART_FROM_CAM_DOWN,
    downward_mount_rotation,
    is_rotation,
    tilt_components_deg,
    tilt_deg,
)

FloatArray = NDArray[np.float64]

LOG = logging.getLogger(__name__)

VALID_DISTORTION_LENGTHS = (4, 5, 8, 12, 14)

# The nominal lens when nothing is calibrated. The paper names the camera (Nikon D3300 or Canon
# EOS Rebel T7, both APS-C, 6000x4000 downsized to 1200x800, section IV-A) but not the lens; we
# assume the kit lens at its widest, 18 mm on a 23.5 mm wide sensor, square pixels, principal
# point at the image centre and no distortion. At 0.5 m this sees about 0.65 m x 0.44 m.
NOMINAL_FOCAL_LENGTH_MM = 18.0
NOMINAL_SENSOR_WIDTH_MM = 23.5
NOMINAL_HEIGHT_M = 0.5
NOMINAL_IMAGE_SIZE_WH = (1200, 800)

# Iterating the undistortion to convergence (OpenCV's default is a fixed 5 iterations, which
# leaves visible errors towards the corners of a strongly distorted image).
_UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 100, 1e-9)

UNCALIBRATED_WARNING = (
    "CAMERA NOT CALIBRATED: using the nominal downward camera ({what}). Spray targets may be "
    "off by centimetres; run `nutsedge calib intrinsics` and `nutsedge calib ground`."
)


class UncalibratedCameraWarning(UserWarning):
    """Issued when a model without calibrated intrinsics or pose is built or loaded."""


def _as_points(points: ArrayLike, name: str) -> FloatArray:
    array = np.asarray(points, dtype=np.float64)
    if array.size == 0:
        return np.zeros((0, 2), dtype=np.float64)
    if array.ndim != 2 or array.shape[1] != 2:
        raise CalibrationError(f"{name}: expected an array of shape [N, 2], got {array.shape}", key=name)
    return array


def _frozen(array: ArrayLike, shape: tuple[int, ...] | None = None) -> FloatArray:
    out = np.array(array, dtype=np.float64)
    if shape is not None:
        out = out.reshape(shape)
    out.setflags(write=False)
    return out


@dataclass(frozen=True, kw_only=True, eq=False)
class CameraModel:
    """Intrinsics, distortion and the camera's pose in the cart frame (FRD, metres).

    ``camera_matrix``: K [3, 3] in pixels for an image of ``image_size_wh``.
    ``distortion``: OpenCV coefficients (k1, k2, p1, p2[, k3[, k4, k5, k6[, s1..s4[, τx, τy]]]]).
    ``rotation_cart_from_cam``: R [3, 3], maps a direction in the camera frame to the cart frame.
    ``camera_position_cart_m``: the camera centre in the cart frame [3].
    ``ground_z_cart_m``: the ground plane z = ground_z_cart_m in the cart frame.
    ``intrinsics_calibrated`` / ``pose_calibrated``: whether K and the pose were measured.
    """

    camera_matrix: FloatArray
    distortion: FloatArray
    image_size_wh: tuple[int, int]
    rotation_cart_from_cam: FloatArray = field(default_factory=lambda: ROTATION_CART_FROM_CAM_DOWN.copy())
    camera_position_cart_m: FloatArray = field(
        default_factory=lambda: np.array([0.0, 0.0, -NOMINAL_HEIGHT_M])
    )
    ground_z_cart_m: float = 0.0
    intrinsics_calibrated: bool = False
    pose_calibrated: bool = False
    rms_reprojection_px: float | None = None
    calibrated_at: str = ""

    def __post_init__(self) -> None:
        k = np.asarray(self.camera_matrix, dtype=np.float64)
        if k.shape != (3, 3) or not np.all(np.isfinite(k)):
            raise CalibrationError(
                f"camera_matrix: expected a finite 3x3 matrix, got {k.shape}", key="camera_matrix"
            )
        if k[0, 0] <= 0 or k[1, 1] <= 0 or not np.allclose(k[2], [0.0, 0.0, 1.0]) or k[1, 0] != 0:
            raise CalibrationError(
                f"camera_matrix: expected [[fx, s, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0, got {k.tolist()}",
                key="camera_matrix",
            )
        dist = np.asarray(self.distortion, dtype=np.float64).ravel()
        if dist.size == 0:
            dist = np.zeros(5)
        if dist.size not in VALID_DISTORTION_LENGTHS or not np.all(np.isfinite(dist)):
            raise CalibrationError(
                f"distortion_coefficients: expected 4, 5, 8, 12 or 14 finite values, got {dist.size}",
                key="distortion_coefficients",
            )
        w, h = (int(v) for v in self.image_size_wh)
        if w <= 0 or h <= 0 or (w, h) != tuple(self.image_size_wh):
            raise CalibrationError(
                f"image_size_wh: expected two positive integers, got {self.image_size_wh}", key="image_size"
            )
        rot = np.asarray(self.rotation_cart_from_cam, dtype=np.float64)
        if not is_rotation(rot, tol=1e-5):
            raise CalibrationError(
                "rotation_cart_from_cam: not a rotation matrix (orthonormal, determinant +1)",
                key="rotation_cart_from_cam",
            )
        pos = np.asarray(self.camera_position_cart_m, dtype=np.float64).ravel()
        if pos.shape != (3,) or not np.all(np.isfinite(pos)):
            raise CalibrationError(
                f"camera_position_cart_m: expected 3 finite values, got {pos.shape}",
                key="camera_position_cart_m",
            )
        if not math.isfinite(self.ground_z_cart_m):
            raise CalibrationError("ground_z_cart_m: must be finite", key="ground_z_cart_m")
        if self.ground_z_cart_m - pos[2] <= 0:
            raise CalibrationError(
                f"camera_position_cart_m: the camera must be above the ground (z < ground_z_cart_m = "
                f"{self.ground_z_cart_m}), got z = {pos[2]}",
                key="camera_position_cart_m",
            )
        if rot[2, 2] <= 0:
            raise CalibrationError(
                "rotation_cart_from_cam: the optical axis must point down towards the ground",
                key="rotation_cart_from_cam",
            )
        object.__setattr__(self, "camera_matrix", _frozen(k))
        object.__setattr__(self, "distortion", _frozen(dist))
        object.__setattr__(self, "image_size_wh", (w, h))
        object.__setattr__(self, "rotation_cart_from_cam", _frozen(rot))
        object.__setattr__(self, "camera_position_cart_m", _frozen(pos))
        object.__setattr__(self, "ground_z_cart_m", float(self.ground_z_cart_m))

    # -- derived quantities -------------------------------------------------------------------

    @property
    def is_calibrated(self) -> bool:
        """True only when both the intrinsics and the pose were measured."""
        return self.intrinsics_calibrated and self.pose_calibrated

    @property
    def height_m(self) -> float:
        """Camera centre height above the ground plane, metres."""
        return float(self.ground_z_cart_m - self.camera_position_cart_m[2])

    @property
    def tilt_deg(self) -> float:
        """Angle between the optical axis and the cart's down axis, degrees."""
        return tilt_deg(self.rotation_cart_from_cam)

    @property
    def tilt_components_deg(self) -> tuple[float, float]:
        """(forward, right) lean of the optical axis, degrees."""
        return tilt_components_deg(self.rotation_cart_from_cam)

    # -- the maps ----------------------------------------------------------------------------

    def pixel_to_ground(self, uv_px: ArrayLike) -> FloatArray:
        """Pixels [N, 2] -> ground points (x, y) [N, 2] in the cart frame, metres.

        Undistorts, back-projects to a ray and intersects the plane z = ``ground_z_cart_m``.
        Rows whose ray does not reach the ground (at or above the horizon) are NaN.
        """
        uv = _as_points(uv_px, "uv_px")
        if uv.shape[0] == 0:
            return np.zeros((0, 2))
        rays_cart = self.pixel_rays_cart(uv)
        origin = self.camera_position_cart_m
        with np.errstate(divide="ignore", invalid="ignore"):
            scale = (self.ground_z_cart_m - origin[2]) / rays_cart[:, 2]
        scale = np.where(scale > 0, scale, np.nan)
        return origin[None, :2] + scale[:, None] * rays_cart[:, :2]

    def pixel_rays_cart(self, uv_px: ArrayLike) -> FloatArray:
        """Pixels [N, 2] -> ray directions [N, 3] in the cart frame (camera z component = 1)."""
        uv = _as_points(uv_px, "uv_px")
        if uv.shape[0] == 0:
            return np.zeros((0, 3))
        xy_norm = cv2.undistortPoints(
            uv.reshape(-1, 1, 2), self.camera_matrix, self.distortion, criteria=_UNDISTORT_CRITERIA
        ).reshape(-1, 2)
        rays_cam = np.column_stack([xy_norm, np.ones(len(xy_norm))])
        return rays_cam @ self.rotation_cart_from_cam.T

    def ground_to_pixel(self, xy_cart_m: ArrayLike) -> FloatArray:
        """Ground points (x, y) [N, 2] in the cart frame, metres -> pixels [N, 2] (distorted).

        Points behind the camera are NaN. Points outside the image are returned as computed.
        """
        xy = _as_points(xy_cart_m, "xy_cart_m")
        if xy.shape[0] == 0:
            return np.zeros((0, 2))
        points_cart = np.column_stack([xy, np.full(len(xy), self.ground_z_cart_m)])
        return self.cart_to_pixel(points_cart)

    def cart_to_pixel(self, points_cart_m: ArrayLike) -> FloatArray:
        """3-D points [N, 3] in the cart frame -> pixels [N, 2]; NaN for points behind the camera."""
        points = np.asarray(points_cart_m, dtype=np.float64).reshape(-1, 3)
        if points.shape[0] == 0:
            return np.zeros((0, 2))
        points_cam = (points - self.camera_position_cart_m) @ self.rotation_cart_from_cam
        uv, _ = cv2.projectPoints(
            points_cam.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), self.camera_matrix, self.distortion
        )
        uv_px = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
        uv_px[points_cam[:, 2] <= 0] = np.nan
        return uv_px

    def image_corners_px(self) -> FloatArray:
        """The image's outer corners [4, 2]: top-left, top-right, bottom-right, bottom-left."""
        w, h = self.image_size_wh
        return np.array([[-0.5, -0.5], [w - 0.5, -0.5], [w - 0.5, h - 0.5], [-0.5, h - 0.5]])

    def footprint_cart_m(self) -> FloatArray:
        """Ground footprint of the image [4, 2] in the cart frame, metres, in the order of
        ``image_corners_px`` (top-left, top-right, bottom-right, bottom-left of the image)."""
        return self.pixel_to_ground(self.image_corners_px())

    def image_centre_px(self) -> FloatArray:
        """Centre of the image [2] in pixels ((w - 1) / 2, (h - 1) / 2)."""
        w, h = self.image_size_wh
        return np.array([(w - 1) / 2.0, (h - 1) / 2.0])

    def m_per_px_at_centre(self) -> float:
        """Ground sampling distance at the image centre, metres per pixel.

        The square root of the ground area one pixel covers there (the Jacobian determinant of
        pixel -> ground), so a tilted camera's unequal along/across sizes average geometrically.
        """
        c = self.image_centre_px()
        d = 0.5
        steps = np.array([[-d, 0.0], [d, 0.0], [0.0, -d], [0.0, d]])
        pts = self.pixel_to_ground(c[None, :] + steps)
        du = (pts[1] - pts[0]) / (2 * d)
        dv = (pts[3] - pts[2]) / (2 * d)
        return float(math.sqrt(abs(du[0] * dv[1] - du[1] * dv[0])))

    # -- variants ----------------------------------------------------------------------------

    def rescaled(self, image_size_wh: tuple[int, int]) -> CameraModel:
        """The same camera for a resized image (same aspect ratio, e.g. 6000x4000 -> 1200x800).

        Refuses (``CalibrationError``) a size whose aspect ratio differs by more than the
        rounding of one pixel: that is a crop or another sensor mode, not a resize.
        """
        new_w, new_h = (int(v) for v in image_size_wh)
        old_w, old_h = self.image_size_wh
        if (new_w, new_h) == (old_w, old_h):
            return self
        if new_w <= 0 or new_h <= 0:
            raise CalibrationError(f"image size must be positive, got {image_size_wh}", key="image_size")
        if abs(new_w - old_w * new_h / old_h) > 1.0 and abs(new_h - old_h * new_w / old_w) > 1.0:
            raise CalibrationError(
                f"the camera file is for {old_w}x{old_h} but the camera delivers {new_w}x{new_h}: "
                "the aspect ratio differs, so it cannot be rescaled. Calibrate at this size "
                "(`nutsedge calib intrinsics`) or set the camera to the calibrated mode.",
                key="image_size",
            )
        sx, sy = new_w / old_w, new_h / old_h
        k = self.camera_matrix.copy()
        # Pixel centres sit at integers, so an edge-to-edge resize maps c -> (c + 0.5) s - 0.5.
        k[0, 0] *= sx
        k[0, 1] *= sx
        k[0, 2] = (k[0, 2] + 0.5) * sx - 0.5
        k[1, 1] *= sy
        k[1, 2] = (k[1, 2] + 0.5) * sy - 0.5
        return dataclasses.replace(self, camera_matrix=k, image_size_wh=(new_w, new_h))

    def with_pose(
        self,
        *,
        rotation_cart_from_cam: ArrayLike,
        camera_position_cart_m: ArrayLike,
        ground_z_cart_m: float,
        pose_calibrated: bool,
    ) -> CameraModel:
        """A copy with another pose."""
        return dataclasses.replace(
            self,
            rotation_cart_from_cam=np.asarray(rotation_cart_from_cam, dtype=np.float64),
            camera_position_cart_m=np.asarray(camera_position_cart_m, dtype=np.float64),
            ground_z_cart_m=float(ground_z_cart_m),
            pose_calibrated=pose_calibrated,
        )

    def describe(self) -> str:
        """A few human-readable lines: lens, pose, footprint, ground sampling distance."""
        k = self.camera_matrix
        fwd, right = self.tilt_components_deg
        foot = self.footprint_cart_m()
        lines = [
            f"image {self.image_size_wh[0]}x{self.image_size_wh[1]} px, fx {k[0, 0]:.2f} fy {k[1, 1]:.2f} "
            f"cx {k[0, 2]:.2f} cy {k[1, 2]:.2f} px, distortion {np.array2string(self.distortion, precision=5)}",
            f"intrinsics {'calibrated' if self.intrinsics_calibrated else 'NOMINAL (uncalibrated)'}"
            + (f", RMS {self.rms_reprojection_px:.3f} px" if self.rms_reprojection_px is not None else "")
            + (f", {self.calibrated_at}" if self.calibrated_at else ""),
            f"pose {'calibrated' if self.pose_calibrated else 'NOMINAL (uncalibrated)'}: height {self.height_m * 1000:.1f} mm "
            f"above the ground, tilt {self.tilt_deg:.2f}° (forward {fwd:.2f}°, right {right:.2f}°), camera at "
            f"x {self.camera_position_cart_m[0]:.3f} y {self.camera_position_cart_m[1]:.3f} "
            f"z {self.camera_position_cart_m[2]:.3f} m (cart FRD), ground z {self.ground_z_cart_m:.3f} m",
            f"ground sampling at the centre {self.m_per_px_at_centre() * 1000:.3f} mm/px",
            "footprint (cart x, y in m; image TL, TR, BR, BL): "
            + ", ".join(f"({x:.3f}, {y:.3f})" for x, y in foot),
        ]
        return "\n".join(lines)


def nominal_camera_matrix(image_size_wh: tuple[int, int]) -> FloatArray:
    """K for the nominal lens (``NOMINAL_FOCAL_LENGTH_MM`` on ``NOMINAL_SENSOR_WIDTH_MM``)."""
    w, h = image_size_wh
    f_px = NOMINAL_FOCAL_LENGTH_MM / NOMINAL_SENSOR_WIDTH_MM * w
    return np.array([[f_px, 0.0, (w - 1) / 2.0], [0.0, f_px, (h - 1) / 2.0], [0.0, 0.0, 1.0]])


def uncalibrated_message(model: CameraModel, *, source: str = "") -> str | None:
    """The CAMERA NOT CALIBRATED line for a model whose intrinsics or pose are nominal, else None."""
    missing = [
        name
        for name, ok in (("intrinsics", model.intrinsics_calibrated), ("pose", model.pose_calibrated))
        if not ok
    ]
    if not missing:
        return None
    return UNCALIBRATED_WARNING.format(
        what=f"{' and '.join(missing)} nominal" + (f", from {source}" if source else "")
    )


def warn_if_uncalibrated(model: CameraModel, *, source: str = "") -> None:
    """Warn (``warnings`` and the log) when the model's intrinsics or pose are nominal."""
    message = uncalibrated_message(model, source=source)
    if message is None:
        return
    LOG.warning(message)
    warnings.warn(message, UncalibratedCameraWarning, stacklevel=3)


def default_camera(
    image_size_wh: tuple[int, int] = NOMINAL_IMAGE_SIZE_WH,
    height_m: float = NOMINAL_HEIGHT_M,
    *,
    camera_xy_cart_m: tuple[float, float] = (0.0, 0.0),
    ground_z_cart_m: float = 0.0,
    yaw_deg: float = 0.0,
    warn: bool = True,
) -> CameraModel:
    """The nominal, uncalibrated model: a downward camera ``height_m`` above the ground.

    Nominal lens (``nominal_camera_matrix``), no distortion, default mount (image up = cart
    forward, image right = cart right; ``calib.frames``). With the defaults the cart origin
    lies on the ground under the camera. Warns loudly (``UncalibratedCameraWarning`` and the
    log) unless ``warn`` is False: for a caller that only borrows its nominal pose while it
    calibrates (``calib.intrinsics``).
    """
    if height_m <= 0:
        raise CalibrationError(f"height_m: must be > 0, got {height_m}", key="height_m")
    model = CameraModel(
        camera_matrix=nominal_camera_matrix(image_size_wh),
        distortion=np.zeros(5),
        image_size_wh=image_size_wh,
        rotation_cart_from_cam=downward_mount_rotation(yaw_deg=yaw_deg),
        camera_position_cart_m=np.array(
            [camera_xy_cart_m[0], camera_xy_cart_m[1], ground_z_cart_m - height_m]
        ),
        ground_z_cart_m=ground_z_cart_m,
    )
    if warn:
        warn_if_uncalibrated(model, source="default_camera")
    return model
