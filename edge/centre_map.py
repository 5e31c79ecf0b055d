"""The model's plant-centre map at the edge: its check, its peaks, and which plant each box holds.

A model trained with ``model.centre_map`` (train/model/centre_map.py) has a graph output
``centre_map`` [1, h, w]: per cell of stride ``stride_px`` (input px) the probability that a plant
centre lies there. Its local maxima over a threshold are plants, counted bottom-up; duplicate
removal (edge.inference.mask_nms) keeps a box whose mask overlaps a stronger one's when the two
boxes hold different peaks: two crowded plants, not one plant twice.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

PROB_SLACK = 1e-4
"""A sigmoid's rounding may show just past [0, 1]; anything further is a broken graph."""


class CentreMapError(ValueError):
    """The metadata's ``centre_map`` entry is malformed (raised as ModelError by the engine)."""


@dataclass(frozen=True, kw_only=True)
class CentreMapSpec:
    """``nutsedge.postprocess``'s ``centre_map``: {"stride_px": 8, "peak_threshold": 0.4}."""

    stride_px: int
    peak_threshold: float


def parse_centre_map_spec(postprocess: dict[str, object]) -> CentreMapSpec | None:
    """The spec in a parsed ``nutsedge.postprocess`` object, or None when it names no centre map."""
    raw = postprocess.get("centre_map")
    if raw is None:
        return None
    if not isinstance(raw, dict):
        raise CentreMapError(
            f"centre_map must be an object like {{'stride_px': 8, 'peak_threshold': 0.4}}, got {raw!r}"
        )
    stride, thr = raw.get("stride_px"), raw.get("peak_threshold")
    if not isinstance(stride, int) or isinstance(stride, bool) or not 1 <= stride <= 64:
        raise CentreMapError(f"centre_map.stride_px must be an int in [1, 64], got {stride!r}")
    if not isinstance(thr, int | float) or isinstance(thr, bool) or not 0 < thr < 1:
        raise CentreMapError(f"centre_map.peak_threshold must be in (0, 1), got {thr!r}")
    return CentreMapSpec(stride_px=stride, peak_threshold=float(thr))


def check_centre_map(
    raw: npt.NDArray[np.floating], *, input_hw: tuple[int, int], stride_px: int
) -> npt.NDArray[np.float32]:
    """The ``centre_map`` output as float32 [h, w]; raises ModelOutputError (edge.inference) when
    it is not [1, H/stride, W/stride] (rounded up) or holds NaN/inf or values outside [0, 1]."""
    from edge.inference import ModelOutputError

    arr = np.asarray(raw)
    h = -(-input_hw[0] // stride_px)
    w = -(-input_hw[1] // stride_px)
    if arr.shape != (1, h, w):
        raise ModelOutputError(
            "wrong_shape",
            f"centre_map must be [1, {h}, {w}] (input / stride {stride_px}), got {list(arr.shape)}",
        )
    m = arr[0].astype(np.float32, copy=False)
    if not np.all(np.isfinite(m)):
        raise ModelOutputError("non_finite", f"centre_map holds {np.count_nonzero(~np.isfinite(m))} NaN/inf")
    if m.min() < -PROB_SLACK or m.max() > 1 + PROB_SLACK:
        raise ModelOutputError(
            "bad_score", f"centre_map must hold probabilities in [0, 1], got {m.min():g}..{m.max():g}"
        )
    return m


def centre_map_peaks(
    prob_map: npt.NDArray[np.float32], *, threshold: float, stride_px: int, scale: float
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float32]]:
    """Plant centres the map finds: (uv [K, 2] in frame px, probability [K]), strongest first.

    A peak is a cell at least ``threshold`` that no 8-neighbour exceeds (a plateau, however
    wide, gives one peak: its first cell in row-major order); its position is the probability-weighted mean of
    the 3 × 3 cells around it (sub-cell), cell (i, j) centred at ((j + 0.5) s, (i + 0.5) s)
    input px; ``scale`` is the letterbox factor (input px per frame px).
    """
    m = np.asarray(prob_map, np.float32)
    if m.size == 0:
        return np.zeros((0, 2)), np.zeros(0, np.float32)
    dilated = cv2.dilate(m, np.ones((3, 3), np.uint8), borderType=cv2.BORDER_CONSTANT, borderValue=0.0)
    cand = (m >= threshold) & (m >= dilated)
    # Two 8-adjacent local maxima are equal, so a connected set of candidates is one plateau:
    # one peak each (its first cell in row-major order), however wide.
    n_comp, labels = cv2.connectedComponents(cand.astype(np.uint8), connectivity=8)
    ys, xs = np.nonzero(cand)
    first: dict[int, int] = {}
    for k, lab in enumerate(labels[ys, xs].tolist()):
        first.setdefault(lab, k)
    keep = sorted(first.values(), key=lambda k: (-float(m[ys[k], xs[k]]), int(ys[k]), int(xs[k])))
    assert len(keep) == n_comp - 1
    uv = np.zeros((len(keep), 2))
    probs = np.zeros(len(keep), np.float32)
    h, w = m.shape
    for n, k in enumerate(keep):
        y, x = int(ys[k]), int(xs[k])
        y0, y1, x0, x1 = max(y - 1, 0), min(y + 2, h), max(x - 1, 0), min(x + 2, w)
        win = m[y0:y1, x0:x1].astype(np.float64)
        gy, gx = np.mgrid[y0:y1, x0:x1]
        total = win.sum()
        cu = (win * (gx + 0.5)).sum() / total
        cv = (win * (gy + 0.5)).sum() / total
        uv[n] = (cu * stride_px / scale, cv * stride_px / scale)
        probs[n] = m[y, x]
    return uv, probs


def claimed_peak(box_xyxy_px: tuple[float, float, float, float], peaks_uv_px: npt.NDArray[np.float64]) -> int:
    """The peak a box holds: of the peaks inside it, the one nearest its centre; -1 when none.
    One peak a box, taken or not: a box whose nearest peak a stronger box holds is a duplicate
    even if another, free peak lies inside it too (that one is usually the neighbour's own).

    Nearest the box's centre, not the centre head's point: in a crowd the head's point drifts to
    the neighbour (session 16: 36 of 67 own-set centres > 30 px off lay nearer the neighbour's),
    a box much less (validation, runs/s17/oracle_peaks.py: +3 points of recall against the head).
    """
    if len(peaks_uv_px) == 0:
        return -1
    x0, y0, x1, y1 = box_xyxy_px
    u, v = peaks_uv_px[:, 0], peaks_uv_px[:, 1]
    inside = (u >= x0) & (u <= x1) & (v >= y0) & (v <= y1)
    if not inside.any():
        return -1
    d = np.hypot(u - (x0 + x1) / 2, v - (y0 + y1) / 2)
    d[~inside] = np.inf
    return int(np.argmin(d))
