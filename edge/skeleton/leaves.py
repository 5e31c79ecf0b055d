"""Steps 4-5 of the decoder: the plant centre and its leaves. Leaf pixels are split by their angle
around a first centre guess, each leaf gets a robust line, and the centre is where the lines meet
(``lines_meeting_point``); the fallbacks (weighted centroid, blurred peak) live here too."""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

from edge.skeleton.params import DecoderParams, F64Array, FloatArray, IntArray


def lines_meeting_point(
    points_xy: npt.NDArray[np.floating],
    directions_xy: npt.NDArray[np.floating],
    weights: npt.NDArray[np.floating],
    *,
    prior_xy: npt.NDArray[np.floating] | None = None,
    prior_weight: float = 0.0,
) -> tuple[F64Array, float]:
    """Weighted least-squares point closest to lines (point, direction): (xy [2], spread).

    Minimises Σ w_k ‖(I - d_k d_kᵀ)(c - p_k)‖² + prior_weight·Σw·‖c - prior‖². spread is
    λ_min/λ_max of the lines' normal matrix (0: parallel lines; 1: evenly spread directions);
    the prior decides the direction the lines leave open (e.g. two collinear leaves).
    The 2×2 normal equations are solved in closed form. Empty input -> (nan, 0).
    """
    p = np.asarray(points_xy, dtype=np.float64).reshape(-1, 2)
    d = np.asarray(directions_xy, dtype=np.float64).reshape(-1, 2)
    wt = np.asarray(weights, dtype=np.float64).reshape(-1)
    total = float(wt.sum()) if len(p) else 0.0
    if total <= 0:
        return np.full(2, np.nan), 0.0
    d = d / np.maximum(np.hypot(d[:, 0], d[:, 1]), 1e-12)[:, None]
    dx, dy = d[:, 0], d[:, 1]
    along = dx * p[:, 0] + dy * p[:, 1]
    a11 = float(wt @ (1.0 - dx * dx))
    a22 = float(wt @ (1.0 - dy * dy))
    a12 = -float(wt @ (dx * dy))
    b1 = float(wt @ (p[:, 0] - dx * along))
    b2 = float(wt @ (p[:, 1] - dy * along))
    half_trace = 0.5 * (a11 + a22)
    radius = math.sqrt(max(0.25 * (a11 - a22) ** 2 + a12 * a12, 0.0))
    lam_max, lam_min = half_trace + radius, half_trace - radius
    spread = max(lam_min, 0.0) / lam_max if lam_max > 0 else 0.0
    if prior_xy is not None and prior_weight > 0:
        lam = prior_weight * total
        prior = np.asarray(prior_xy, dtype=np.float64).reshape(2)
        a11, a22 = a11 + lam, a22 + lam
        b1, b2 = b1 + lam * float(prior[0]), b2 + lam * float(prior[1])
    elif spread <= 1e-9:
        return np.full(2, np.nan), spread
    det = a11 * a22 - a12 * a12
    if det <= 0:
        return np.full(2, np.nan), spread
    return np.array([(a22 * b1 - a12 * b2) / det, (a11 * b2 - a12 * b1) / det]), spread


def _robust_meeting_point(
    p: F64Array,
    d: F64Array,
    w: F64Array,
    scale_px: float,
    prior_xy: F64Array | None = None,
    prior_weight: float = 0.0,
) -> tuple[F64Array, float]:
    """lines_meeting_point refined by 4 rounds of Cauchy re-weighting (scale_px) against outliers."""
    c, spread = lines_meeting_point(p, d, w, prior_xy=prior_xy, prior_weight=prior_weight)
    normal = np.stack([-d[:, 1], d[:, 0]], axis=1)
    for _ in range(4):
        if not np.all(np.isfinite(c)):
            break
        resid = np.abs(((c[None] - p) * normal).sum(1))
        wr = w / (1.0 + (resid / scale_px) ** 2)
        c_new, spread = lines_meeting_point(p, d, wr, prior_xy=prior_xy, prior_weight=prior_weight)
        if not np.all(np.isfinite(c_new)):
            break
        c = c_new
    return c, spread


def weighted_centroid(s: FloatArray, threshold: float) -> tuple[float, float] | None:
    """Probability-weighted centroid of the pixels above threshold (map px), or None."""
    weights = np.where(s > threshold, s, 0.0).astype(np.float64)
    total = float(weights.sum())
    if total <= 0:
        return None
    h, w = s.shape
    return (
        float(weights.sum(0) @ (np.arange(w) + 0.5)) / total,
        float(weights.sum(1) @ (np.arange(h) + 0.5)) / total,
    )


def blurred_peak(s: FloatArray, sigma_px: float) -> tuple[float, float]:
    """The maximum of the map blurred with ``sigma_px`` (map px, pixel centre)."""
    blurred = cv2.GaussianBlur(s, (0, 0), sigma_px)
    row, col = np.unravel_index(int(np.argmax(blurred)), blurred.shape)
    return (float(col) + 0.5, float(row) + 0.5)


def core_point(s: FloatArray) -> F64Array:
    """First centre guess: the deepest point of the region above half the map's peak.

    Leaves overlap at the centre, so the star-shaped region is widest there: the maximum of its
    distance transform (cv2.distanceTransform), averaged over ties, map px.
    """
    region = (s > 0.5 * float(s.max())).astype(np.uint8)
    dist = cv2.distanceTransform(region, cv2.DIST_L2, 5)
    rows, cols = np.nonzero(dist >= float(dist.max()) - 0.5)
    return np.array([cols.mean() + 0.5, rows.mean() + 0.5], dtype=np.float64)


def _angular_labels(xy: F64Array, w: F64Array, c: F64Array, params: DecoderParams) -> tuple[IntArray, int]:
    """Split ridge pixels into leaves by their angle around c: (leaf of each pixel [N], -1 for
    none; number of leaves K).

    Pixels within ``centre_disk_px`` of c are left out. A weighted 1° histogram of the angles,
    smoothed circularly (σ 3°), has one peak per leaf; peaks closer than
    ``leaf_separation_deg`` are one leaf; each pixel joins the nearest peak in angle (if within
    ``leaf_separation_deg``), and leaves of fewer than ``min_leaf_px`` pixels are dropped.
    Fragments of one leaf broken by a noisy map so stay one leaf.
    """
    labels = np.full(len(xy), -1, dtype=np.intp)
    d = xy - c[None]
    idx_out = np.flatnonzero(np.hypot(d[:, 0], d[:, 1]) > params.centre_disk_px)
    if len(idx_out) < params.min_leaf_px:
        return labels, 0
    ang_deg = np.degrees(np.arctan2(d[idx_out, 1], d[idx_out, 0])) % 360.0
    hist = np.bincount(np.minimum(ang_deg.astype(np.int64), 359), weights=w[idx_out], minlength=360)
    kern = np.exp(-0.5 * (np.arange(-9, 10) / 3.0) ** 2)
    smooth = np.convolve(np.concatenate([hist[-9:], hist, hist[:9]]), kern, mode="valid")
    half = max(int(params.leaf_separation_deg // 2), 1)
    ring = np.concatenate([smooth[-half:], smooth, smooth[:half]])
    window_max = np.max(np.lib.stride_tricks.sliding_window_view(ring, 2 * half + 1), axis=1)
    peaks = np.flatnonzero((smooth >= window_max) & (smooth > 0))
    if len(peaks) > 1:  # a flat top gives neighbouring equal maxima: keep the first of a run
        keep = np.concatenate([[True], np.diff(peaks) > 1])
        if peaks[0] == 0 and peaks[-1] == 359:
            keep[0] = False
        peaks = peaks[keep] if keep.any() else peaks[:1]
    if len(peaks) == 0:
        return labels, 0
    diff = np.abs(((ang_deg[:, None] - (peaks[None, :] + 0.5)) + 180.0) % 360.0 - 180.0)
    nearest = np.argmin(diff, axis=1)
    near_enough = diff[np.arange(len(diff)), nearest] <= params.leaf_separation_deg
    members = idx_out[near_enough]
    peak_of = nearest[near_enough]
    big = np.bincount(peak_of, minlength=len(peaks)) >= params.min_leaf_px
    renumber = np.where(big, np.cumsum(big) - 1, -1)
    labels[members] = renumber[peak_of]
    return labels, int(big.sum())


@dataclass(frozen=True)
class _Leaves:
    """K leaves fitted to the ridge pixels, map px (arrays over leaves, and over ridge pixels)."""

    point: F64Array  # [K, 2] a point on each fitted line
    direction: F64Array  # [K, 2] unit, pointing away from the centre it was split around
    t_in: F64Array  # [K] extent of its pixels along the line
    t_out: F64Array  # [K]
    labels: IntArray  # [N] leaf of each ridge pixel, -1 for none
    pix_t: F64Array  # [N] position of each ridge pixel along its leaf's line (0 for none)

    @property
    def n(self) -> int:
        return len(self.point)


def fit_leaves(xy: F64Array, w: F64Array, c: F64Array, params: DecoderParams) -> _Leaves:
    """Split the ridge pixels around c (_angular_labels) and fit one line to each leaf.

    cv2.fitLine (DIST_HUBER) per leaf, 3-8 calls: on the benchmark's clean maps it put the
    centre 0.6 px (p50) from the truth where a plain least-squares principal axis, vectorised
    over the leaves, gave 0.9 px. Projections and extents are computed for all leaves at once.
    """
    labels, k = _angular_labels(xy, w, c, params)
    sel = np.flatnonzero(labels >= 0)
    lab, pts = labels[sel], xy[sel]
    line = np.zeros((k, 4))
    for j in range(k):  # per leaf, not per pixel
        line[j] = cv2.fitLine(pts[lab == j].astype(np.float32), cv2.DIST_HUBER, 0, 0.01, 0.01).ravel()
    direction, point = line[:, :2], line[:, 2:]
    count = np.maximum(np.bincount(lab, minlength=k), 1)[:, None]
    centroid = np.stack([np.bincount(lab, pts[:, 0], k), np.bincount(lab, pts[:, 1], k)], axis=1) / count
    direction = direction * np.where(((centroid - c[None]) * direction).sum(1) < 0, -1.0, 1.0)[:, None]
    t = ((pts - point[lab]) * direction[lab]).sum(1)
    t_in, t_out = np.full(k, np.inf), np.full(k, -np.inf)
    np.minimum.at(t_in, lab, t)
    np.maximum.at(t_out, lab, t)
    pix_t = np.zeros(len(xy))
    pix_t[sel] = t
    return _Leaves(point=point, direction=direction, t_in=t_in, t_out=t_out, labels=labels, pix_t=pix_t)


_CAUCHY_SCALE_PX = 5.0
"""Residual scale (frame px) of the Cauchy re-weighting of the leaf lines: half a leaf's width."""


def leaf_centre(
    leaves: _Leaves,
    core_xy: F64Array,
    shape_hw: tuple[int, int],
    params: DecoderParams,
    map_per_frame_px: float,
) -> F64Array | None:
    """Weighted LS meeting point of the leaf lines (weight: leaf length in px), or None.

    The core point enters as a weak prior (``core_prior_weight``) that only matters along a
    direction the lines leave open (near-parallel leaves). map_per_frame_px: the map's scale
    (map px per frame px), which scales the Cauchy residual scale.
    """
    if leaves.n < 2:
        return None
    wts = np.maximum(leaves.t_out - leaves.t_in, 1.0)
    c, spread = _robust_meeting_point(
        leaves.point,
        leaves.direction,
        wts,
        _CAUCHY_SCALE_PX * map_per_frame_px,
        core_xy,
        params.core_prior_weight,
    )
    if spread < params.min_line_spread:
        return None
    h, w = shape_hw
    m = params.centre_margin_px
    inside = bool(np.all(np.isfinite(c))) and -m <= c[0] <= w + m and -m <= c[1] <= h + m
    return c if inside else None


BORDER_PX = 2.0
"""A leaf end closer than this to the map's edge (frame px; at least 1 px of a reduced map) is
taken as cut by the box or frame."""


def tip_overshoot_px(p_leaf: F64Array, params: DecoderParams) -> F64Array:
    """Length of ridge an NSPM-shaped map keeps beyond a tip: σ_eff·sqrt(2 ln(p_leaf / t)), [K]."""
    if params.nspm_sigma_px is None:
        return np.zeros(len(p_leaf))
    sigma_eff = math.hypot(params.nspm_sigma_px, params.blur_sigma_px)
    ratio = np.maximum(p_leaf / params.threshold, 1.0)
    result: F64Array = sigma_eff * np.sqrt(2.0 * np.log(ratio))
    return result
