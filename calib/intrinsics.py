"""Intrinsic calibration from views of a board (``cv2.calibrateCameraExtended``).

Views where the board is not found are listed, not fatal; too few views is a
``CalibrationError``. Reports the RMS reprojection error and each view's RMS.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field
from datetime import UTC, datetime

import cv2
import numpy as np
from numpy.typing import NDArray

from calib.boards import BoardDetection, BoardSpec, GrayImage
from calib.errors import CalibrationError
from calib.model import NOMINAL_HEIGHT_M, CameraModel, FloatArray, default_camera

DEFAULT_MIN_VIEWS = 5


@dataclass(frozen=True, kw_only=True, eq=False)
class IntrinsicsResult:
    """What a calibration found: K, distortion, errors, and which views were used or not."""

    camera_matrix: FloatArray
    distortion: FloatArray
    image_size_wh: tuple[int, int]
    rms_px: float
    per_view_rms_px: dict[str, float]
    not_found: tuple[str, ...]
    std_intrinsics: FloatArray = field(default_factory=lambda: np.zeros(0))

    def to_camera(
        self, *, pose_from: CameraModel | None = None, height_m: float = NOMINAL_HEIGHT_M
    ) -> CameraModel:
        """A camera model with these intrinsics and the pose of ``pose_from`` (else nominal)."""
        if pose_from is None:  # only its nominal pose is used: no "not calibrated" warning here
            pose_from = default_camera(self.image_size_wh, height_m, warn=False)
        return CameraModel(
            camera_matrix=self.camera_matrix,
            distortion=self.distortion,
            image_size_wh=self.image_size_wh,
            rotation_cart_from_cam=pose_from.rotation_cart_from_cam,
            camera_position_cart_m=pose_from.camera_position_cart_m,
            ground_z_cart_m=pose_from.ground_z_cart_m,
            intrinsics_calibrated=True,
            pose_calibrated=pose_from.pose_calibrated,
            rms_reprojection_px=self.rms_px,
            calibrated_at=datetime.now(UTC).isoformat(timespec="seconds"),
        )

    def report(self) -> str:
        k = self.camera_matrix
        lines = [
            f"views used: {len(self.per_view_rms_px)}, board not found in: {len(self.not_found)}",
            f"RMS reprojection error: {self.rms_px:.4f} px",
            f"fx {k[0, 0]:.3f} fy {k[1, 1]:.3f} cx {k[0, 2]:.3f} cy {k[1, 2]:.3f} px",
            f"distortion: {np.array2string(self.distortion, precision=6)}",
            "per-view RMS (px):",
            *(f"  {name}: {err:.4f}" for name, err in self.per_view_rms_px.items()),
        ]
        if self.not_found:
            lines.append("board not found (skipped):")
            lines.extend(f"  {name}" for name in self.not_found)
        return "\n".join(lines)


def detect_views(
    images: Iterable[tuple[str, GrayImage]], board: BoardSpec
) -> tuple[dict[str, BoardDetection], list[str], tuple[int, int] | None]:
    """Detect ``board`` in each named grey image: (detections, names not found, image size)."""
    found: dict[str, BoardDetection] = {}
    missing: list[str] = []
    size: tuple[int, int] | None = None
    for name, gray in images:
        wh = (int(gray.shape[1]), int(gray.shape[0]))
        if size is None:
            size = wh
        elif wh != size:
            raise CalibrationError(
                f"{name}: image is {wh[0]}x{wh[1]} but earlier ones are {size[0]}x{size[1]}; "
                "calibrate one camera mode at a time",
                key="images",
            )
        detection = board.detect(gray)
        if detection is None or detection.count < board.min_points:
            missing.append(name)
        else:
            found[name] = detection
    return found, missing, size


def calibrate_intrinsics(
    detections: dict[str, BoardDetection],
    image_size_wh: tuple[int, int],
    *,
    not_found: Iterable[str] = (),
    min_views: int = DEFAULT_MIN_VIEWS,
    rational_model: bool = False,
) -> IntrinsicsResult:
    """Calibrate K and distortion (5 coefficients, or 8 with ``rational_model``)."""
    missing = tuple(not_found)
    if len(detections) < min_views:
        raise CalibrationError(
            f"the board was found in {len(detections)} view(s), at least {min_views} are needed "
            f"({len(missing)} view(s) without a board). Capture more views covering the whole image, "
            "at several tilts, and check the board size arguments.",
            key="views",
        )
    names = list(detections)
    obj: list[NDArray[np.float32]] = [detections[n].object_points_m.astype(np.float32) for n in names]
    img: list[NDArray[np.float32]] = [
        detections[n].image_points_px.astype(np.float32).reshape(-1, 1, 2) for n in names
    ]
    flags = cv2.CALIB_RATIONAL_MODEL if rational_model else 0
    criteria = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 100, 1e-12)
    # Without CALIB_USE_INTRINSIC_GUESS the initial K and distortion are not read.
    k0, dist0 = np.eye(3), np.zeros(8 if rational_model else 5)
    try:
        rms, k, dist, _, _, std_intr, _, per_view = cv2.calibrateCameraExtended(
            obj, img, image_size_wh, k0, dist0, flags=flags, criteria=criteria
        )
    except cv2.error as exc:
        raise CalibrationError(f"calibration failed in OpenCV: {str(exc).strip().splitlines()[-1]}") from exc
    return IntrinsicsResult(
        camera_matrix=np.asarray(k, dtype=np.float64),
        distortion=np.asarray(dist, dtype=np.float64).ravel(),
        image_size_wh=image_size_wh,
        rms_px=float(rms),
        per_view_rms_px={n: float(e) for n, e in zip(names, np.asarray(per_view).ravel(), strict=True)},
        not_found=missing,
        std_intrinsics=np.asarray(std_intr, dtype=np.float64).ravel(),
    )
