"""A green-pixel threshold detector: the kind of detector low-cost weed sprayers use today.

Nutsedge is lighter and more yellow than bermudagrass, so a plant pixel has a high yellowness
R - B and is green (excess green ExG = 2G - R - B > 0) and bright (G high). The frame is
reduced by ``reduce`` (cv2.INTER_AREA, which also averages the sensor noise away), thresholded,
cleaned with a morphological opening and closing, and every connected component of at least
``min_area_m2`` (at the camera's ground sampling distance) becomes one plant: its box, and as
its "probability map" the component's mask, blurred, at box resolution in the frame, so the
daemon's decoder and the rest of the loop run unchanged. No learning, no skeleton: the
comparison with the learned model shows what the model buys.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

from edge.inference import InferenceResult, Instance


@dataclass(frozen=True)
class GreenParams:
    min_yellow: float = 50.0
    """Threshold on R - B (0-255 units); the demo field's turf is below ~45 at its 99th percentile."""
    min_green: float = 95.0
    """Threshold on G; nutsedge is lighter than the turf."""
    reduce: int = 4
    """Work on the frame reduced this many times in each direction."""
    min_area_m2: float = 4e-4
    """Smallest plant (mask area on the ground) kept; smaller blobs are noise or leaf tips."""
    m_per_px: float = 5.4e-4
    """Ground sampling distance of the full frame (the nominal camera's at its centre)."""

    def __post_init__(self) -> None:
        if self.reduce < 1 or not self.m_per_px > 0 or self.min_area_m2 < 0:
            raise ValueError(
                f"green detector: reduce >= 1, m_per_px > 0 and min_area_m2 >= 0 needed, got {self}"
            )


def _check_frame(frame_rgb: npt.NDArray[np.uint8]) -> None:
    if frame_rgb.dtype != np.uint8 or frame_rgb.ndim != 3 or frame_rgb.shape[2] != 3:
        raise ValueError(f"a frame must be uint8 RGB [H, W, 3], got {frame_rgb.dtype} {frame_rgb.shape}")


def _reduced(frame_rgb: npt.NDArray[np.uint8], reduce: int) -> npt.NDArray[np.uint8]:
    """The frame shrunk ``reduce`` times (INTER_AREA: it also averages the sensor noise away)."""
    h, w = frame_rgb.shape[:2]
    small = cv2.resize(frame_rgb, (max(w // reduce, 1), max(h // reduce, 1)), interpolation=cv2.INTER_AREA)
    return np.asarray(small, np.uint8)


def _cleaned(on: npt.NDArray[np.uint8], open_kernel: npt.NDArray[np.uint8]) -> npt.NDArray[np.uint8]:
    """A 0/1 mask opened with ``open_kernel`` (specks out), then closed with a 7×7 disc (gaps shut)."""
    m = np.asarray(cv2.morphologyEx(on, cv2.MORPH_OPEN, open_kernel), np.uint8)
    return np.asarray(
        cv2.morphologyEx(m, cv2.MORPH_CLOSE, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (7, 7))), np.uint8
    )


class GreenThresholdDetector:
    """``infer(frame_rgb) -> InferenceResult`` like ``edge.inference.Detector`` (module docstring)."""

    runtime_name = "green_threshold"

    def __init__(self, *, params: GreenParams = GreenParams()) -> None:
        self.params = params

    def mask(self, frame_rgb: npt.NDArray[np.uint8]) -> npt.NDArray[np.uint8]:
        """The cleaned plant mask (0/1) of the reduced frame."""
        p = self.params
        img = _reduced(frame_rgb, p.reduce).astype(np.int16)
        r, g, b = img[..., 0], img[..., 1], img[..., 2]
        on = ((r - b) > p.min_yellow) & (g > p.min_green) & ((2 * g - r - b) > 0)
        return _cleaned(
            on.astype(np.uint8), np.asarray(cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (3, 3)), np.uint8)
        )

    def infer(self, frame_rgb: npt.NDArray[np.uint8]) -> InferenceResult:
        t0 = time.perf_counter()
        p = self.params
        _check_frame(frame_rgb)
        h, w = frame_rgb.shape[:2]
        m = self.mask(frame_rgb)
        min_px = p.min_area_m2 / (p.m_per_px * p.m_per_px) / ((w / m.shape[1]) * (h / m.shape[0]))
        instances = instances_from_mask(m, (w, h), min_area_px=min_px)
        return InferenceResult(
            instances=tuple(instances), timings_ms={self.runtime_name: (time.perf_counter() - t0) * 1e3}
        )


def instances_from_mask(
    mask: npt.NDArray[np.uint8], frame_wh: tuple[int, int], *, min_area_px: float
) -> list[Instance]:
    """One plant per 8-connected component of a (reduced) 0/1 mask with at least ``min_area_px``
    mask pixels: its box in frame pixels and, as its P_o, the component blurred at box resolution."""
    w, h = frame_wh
    sx, sy = w / mask.shape[1], h / mask.shape[0]
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    instances: list[Instance] = []
    for k in range(1, n):
        x, y, bw, bh, area = (int(v) for v in stats[k])
        if area < min_area_px:
            continue
        crop = (labels[y : y + bh, x : x + bw] == k).astype(np.float32)
        u0, v0 = int(np.floor(x * sx)), int(np.floor(y * sy))
        u1, v1 = min(int(np.ceil((x + bw) * sx)), w), min(int(np.ceil((y + bh) * sy)), h)
        prob = cv2.resize(crop, (max(u1 - u0, 1), max(v1 - v0, 1)), interpolation=cv2.INTER_LINEAR)
        prob = np.clip(cv2.GaussianBlur(prob, (0, 0), 2.0), 0.0, 1.0).astype(np.float32)
        score = float(min(1.0, 0.5 + area / (4 * max(min_area_px, 1.0))))
        instances.append(
            Instance(
                box_xyxy_px=(float(u0), float(v0), float(u1), float(v1)),
                score=score,
                prob_box=prob,
                offset_uv_px=(u0, v0),
            )
        )
    return instances


@dataclass(frozen=True)
class ExgOtsuParams:
    reduce: int = 4
    """Work on the frame reduced this many times in each direction."""
    min_area_frac: float = 2e-4
    """Smallest plant kept, as a share of the frame's area (0.02 %: 216 px of a 1200x900 frame)."""

    def __post_init__(self) -> None:
        if self.reduce < 1 or not 0 <= self.min_area_frac < 1:
            raise ValueError(f"ExG/Otsu detector: reduce >= 1 and 0 <= min_area_frac < 1 needed, got {self}")


class ExgOtsuDetector:
    """The colour-index detector of low-cost sprayers (Woebbecke et al. 1995; Meyer & Neto 2008):
    excess green ExG = 2g - r - b on chromatic coordinates, Otsu's threshold chosen per frame,
    a morphological opening and closing, one plant per connected component. It tells vegetation
    from soil; it cannot tell a weed from a crop, nor from green turf."""

    runtime_name = "exg_otsu"

    def __init__(self, *, params: ExgOtsuParams = ExgOtsuParams()) -> None:
        self.params = params

    def mask(self, frame_rgb: npt.NDArray[np.uint8]) -> npt.NDArray[np.uint8]:
        f = _reduced(frame_rgb, self.params.reduce).astype(np.float32)
        total = f.sum(axis=2)
        total[total == 0] = 1.0
        exg = (2 * f[..., 1] - f[..., 0] - f[..., 2]) / total
        scaled = np.clip((exg + 1.0) * (255.0 / 3.0), 0, 255).astype(np.uint8)  # [-1, 2] -> [0, 255]
        _, on = cv2.threshold(scaled, 0, 1, cv2.THRESH_BINARY + cv2.THRESH_OTSU)
        return _cleaned(np.asarray(on, np.uint8), np.ones((3, 3), np.uint8))

    def infer(self, frame_rgb: npt.NDArray[np.uint8]) -> InferenceResult:
        t0 = time.perf_counter()
        _check_frame(frame_rgb)
        h, w = frame_rgb.shape[:2]
        m = self.mask(frame_rgb)
        min_px = self.params.min_area_frac * m.shape[0] * m.shape[1]
        instances = instances_from_mask(m, (w, h), min_area_px=min_px)
        return InferenceResult(
            instances=tuple(instances), timings_ms={self.runtime_name: (time.perf_counter() - t0) * 1e3}
        )
