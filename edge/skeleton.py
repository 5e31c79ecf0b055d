"""Skeleton decoder, paper III-B.4: P_o of one plant -> skeleton pixels S_o, leaf segments, centre.

Steps (all array operations with OpenCV / numpy; no per-pixel Python loops):

1. Pre-processing: morphological dilation then erosion (a closing) and a Gaussian blur, which
   smooth the model's probability map P_o (III-B.4).
2. Non-maximum-suppression skeleton selection as in Hi-Fi: the ridge direction comes from the
   Hessian of the smoothed map (cv2.Sobel); a pixel survives when it is a maximum across the
   ridge (direction quantised to 4, compared with its two neighbours by array shifts), lies
   above ``threshold``, and the map really curves down across it (a plateau is no ridge).
3. Thinning to one-pixel 8-connected lines (vectorised Zhang-Suen with a 256-entry look-up
   table; ``cv2.ximgproc`` is not in opencv-python-headless), removal of tiny components, and
   of staircase corners (so a line has one pixel per step, like the labels drawn by cv2.line).
4. Leaves: a first centre guess is the least-squares meeting point of the ridge tangents; the
   skeleton is cut by a disk around it and every remaining component is one leaf, fitted with
   ``cv2.fitLine`` and clipped to its pixels' extent. The plant centre (the spray target) is the
   weighted least-squares meeting point of the leaf lines, refined with Cauchy weights; with
   fewer than two leaves, near-parallel leaves, or a point far outside the map, it falls back to
   the probability-weighted centroid of the map (``centre_method`` says which).
5. Tips: the ridge stops at a leaf's tip (optionally trimmed, see ``nspm_sigma_px``). Inner ends: near the centre the leaves' Gaussians add up to a plateau (clipped at 1)
   that has no ridge, so each leaf is extended along its line to the centre, and those bridges
   are drawn into the skeleton mask, which is then connected through the centre.

Coordinates: pixel (col, row) of a map is the point (col + 0.5, row + 0.5) of that map, the
convention of the labels' segments (train/synth/nspm.py); ``offset_uv_px`` (the map's top-left
pixel in the frame) turns map coordinates into frame coordinates (u, v) px.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Literal

import cv2
import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float32]
BoolArray = npt.NDArray[np.bool_]
CentreMethod = Literal["segments", "centroid", "none"]

DEFAULT_NSPM_SIGMA_PX = 12.0
"""σ of the NSPM the model was trained on (eq. (3), paper IV-A.2); the model file carries it."""


@dataclass(frozen=True, kw_only=True)
class DecoderParams:
    """Parameters of the skeleton decoder, each default with the reason for it.

    Lengths (``*_px``, pixel counts, curvature per px²) are in frame px, i.e. px of the map at
    box resolution; where ``max_map_side_px`` reduces a map by s (map px per frame px), the
    decoder scales them to the reduced map (lengths × s, counts × s, curvature ÷ s²).

    close_kernel_px: 5 — side of the elliptic kernel of the dilation+erosion (a closing). A 28×28
        RoI map pasted over a 300 px box is ~11 px a cell, so bilinear up-sampling leaves
        shallow dents and cell seams along a leaf; a 5 px closing bridges them without merging
        leaves, which the NSPM (σ = 12 px) keeps > 20 px apart beyond the plateau at the centre.
    blur_sigma_px: 2.0 — Gaussian blur after the closing. The second derivatives of the NMS
        step amplify pixel noise; 2 px removes it while moving a 12 px-wide ridge by < 1 px.
    threshold: 0.3 — minimum smoothed probability of a skeleton pixel. The NSPM is 1 on a midrib
        and a trained model's peak is lower (~0.7 on noisy maps), so 0.3 keeps faint leaves while
        staying above the background of a KL-trained map (which is ~0 outside the leaves).
    orientation_sigma_px: 3.0 — window (Gaussian σ) of the structure tensor that gives the
        direction across the ridge: the mean gradient direction of the ridge's two flanks. A
        window of ~¼ of the NSPM σ sees both flanks of a midrib yet stays local. Unlike the
        Hessian, this direction is right at a leaf's tip and at the end of the NSPM's flat
        midrib (there the map falls off along the leaf, so NMS along the leaf drops it).
    min_curvature: 1e-3 — minimum of minus the second difference across the ridge (probability
        / px²). A Gaussian ridge of peak p and σ 12 px has p / σ² ≈ 0.005 (p = 0.7), a flat
        plateau ~0; 1e-3 separates them, so a saturated blob yields no spurious maxima.
    min_component_px: 10 — thinned components smaller than this are noise, not leaves (a
        nutsedge leaf is 40-150 px long in a 1200×800 frame from 0.5 m).
    leaf_separation_deg: 15.0 — leaves closer than this in angle around the centre are one leaf.
        Two leaves < ~20° apart share one ridge of the σ = 12 px NSPM over most of their length
        anyway; 15° still separates the leaves of a typical 3-8 leaf rosette.
    centre_disk_px: 10.0 — radius of the disk around the first centre guess cut out of the
        skeleton to separate the leaves, about one leaf width (7-13 px).
    min_leaf_px: 6 — a leaf component needs this many pixels to get a line fitted.
    core_prior_weight: 0.002 — weight (share of the total leaf weight) of the first centre guess,
        the deepest point of the map's star-shaped core, in the leaves' meeting point. Lines
        meeting at a clear angle outweigh it (on 200 synthetic plants 0.02 doubled the p50
        centre error of clean maps from 1.0 to 1.9 px, the core guess being ~12 px off);
        two near-collinear leaves leave the position along them open and the core decides it.
    min_line_spread: 0.03 — smallest eigenvalue ratio of the lines' normal equations; 0.03 is
        two lines ~20° apart. Below it the leaves are (near-)parallel, e.g. one straight leaf
        split in two, the meeting point is ill-conditioned and the centroid is used instead.
    centre_margin_px: 16.0 — a meeting point further than this outside the map is rejected (the
        centre of a plant cut by the frame border may lie a little outside the frame, but a
        point far outside comes from a fit gone wrong).
    nspm_sigma_px: None — off. With σ (the training NSPM's, 12 px) the decoder trims
        σ·sqrt(2·ln(p_leaf / threshold)) px off each free tip, the ridge a Hessian-directed NMS
        keeps in the Gaussian tail beyond a tip. The structure-tensor direction already stops
        the ridge at the tip: on 100 synthetic plants with tips 30 px inside the box the tip
        error was 0.7 px (p50) without trimming and 18.4 px with it, so it stays off.
    max_map_side_px: 80 — a map whose longer side is longer is reduced (cv2.INTER_AREA, an
        average over each reduced pixel's footprint) until it is this long, decoded, and mapped
        back to frame px; None decodes at box resolution. The map carries no more detail than
        its 28×28 RoI cells: at 80 px a 300 px box keeps ~2.9 px a cell and the NSPM's σ = 12 px
        becomes >= 3.2 px, still a ridge NMS resolves, and decoding costs a fraction of the box
        resolution's (benchmarks/bench_decoder.py compares both, accuracy and time).
    """

    close_kernel_px: int = 5
    blur_sigma_px: float = 2.0
    threshold: float = 0.3
    orientation_sigma_px: float = 3.0
    min_curvature: float = 1e-3
    min_component_px: int = 10
    leaf_separation_deg: float = 15.0
    centre_disk_px: float = 10.0
    min_leaf_px: int = 6
    core_prior_weight: float = 0.002
    min_line_spread: float = 0.03
    centre_margin_px: float = 16.0
    nspm_sigma_px: float | None = None
    max_map_side_px: int | None = 80

    def __post_init__(self) -> None:
        checks = {
            "close_kernel_px": self.close_kernel_px >= 1,
            "blur_sigma_px": self.blur_sigma_px >= 0,
            "threshold": 0.0 < self.threshold < 1.0,
            "min_curvature": self.min_curvature >= 0,
            "orientation_sigma_px": self.orientation_sigma_px > 0,
            "min_component_px": self.min_component_px >= 1,
            "leaf_separation_deg": 2.0 <= self.leaf_separation_deg <= 90.0,
            "centre_disk_px": self.centre_disk_px >= 0,
            "min_leaf_px": self.min_leaf_px >= 2,
            "core_prior_weight": self.core_prior_weight >= 0,
            "min_line_spread": 0.0 <= self.min_line_spread < 1.0,
            "centre_margin_px": self.centre_margin_px >= 0,
            "nspm_sigma_px": self.nspm_sigma_px is None or self.nspm_sigma_px > 0,
            "max_map_side_px": self.max_map_side_px is None or self.max_map_side_px >= 16,
        }
        for name, ok in checks.items():
            if not ok:
                raise ValueError(f"DecoderParams.{name}: out of range, got {getattr(self, name)!r}")


@dataclass(frozen=True, kw_only=True)
class DecodedPlant:
    """One decoded plant, paper III-B.4.

    skeleton_mask: bool [h, w] S_o over the input map (map coordinates; see ``offset_uv_px``).
    segments_px: float32 [K, 4] leaf segments (u1, v1, u2, v2) in frame px, inner end first.
    centre_px: (u, v) frame px, or None when nothing was decoded (centre_method "none").
    mean_prob: mean input probability over the skeleton pixels (0 for an empty skeleton).
    score: the detector's score for the instance, when the caller gave one.
    """

    skeleton_mask: BoolArray
    segments_px: FloatArray
    centre_px: tuple[float, float] | None
    centre_method: CentreMethod
    offset_uv_px: tuple[int, int] = (0, 0)
    mean_prob: float = 0.0
    score: float | None = None
    extra: dict[str, float] = field(default_factory=dict)

    @property
    def skeleton_uv_px(self) -> FloatArray:
        """S_o as float32 [N, 2] pixel centres (u, v) in frame px."""
        rows, cols = np.nonzero(self.skeleton_mask)
        return np.stack(
            [cols + 0.5 + self.offset_uv_px[0], rows + 0.5 + self.offset_uv_px[1]], axis=1
        ).astype(np.float32)

    @property
    def n_leaves(self) -> int:
        return int(len(self.segments_px))


# --------------------------------------------------------------------------- thinning


import os
ZS_MIN_B = int(os.environ.get("ZSB", "3"))
SUBPIX = os.environ.get("SUB", "1") == "1"
GAP = int(os.environ.get("GAP", "1"))


def _zhang_suen_luts() -> tuple[npt.NDArray[np.bool_], npt.NDArray[np.bool_]]:
    """Deletion tables of the two Zhang-Suen sub-iterations over the 8-neighbour code.

    Bit i of the code is neighbour P(i+2) of Zhang & Suen (1984): P2 = north, then clockwise.
    """
    lut1 = np.zeros(256, dtype=bool)
    lut2 = np.zeros(256, dtype=bool)
    for code in range(256):  # 256 table entries built once at import, not a per-pixel loop
        p = [(code >> i) & 1 for i in range(8)]  # p[0]=P2 ... p[7]=P9
        b = sum(p)
        a = sum(1 for i in range(8) if p[i] == 0 and p[(i + 1) % 8] == 1)
        if not (ZS_MIN_B <= b <= 6 and a == 1):
            continue
        p2, _p3, p4, _p5, p6, _p7, p8, _p9 = p
        lut1[code] = p2 * p4 * p6 == 0 and p4 * p6 * p8 == 0
        lut2[code] = p2 * p4 * p8 == 0 and p2 * p6 * p8 == 0
    return lut1, lut2


_ZS_LUT1, _ZS_LUT2 = _zhang_suen_luts()
# (d_row, d_col) of P2..P9, the bit order of the tables.
_NEIGHBOURS = ((-1, 0), (-1, 1), (0, 1), (1, 1), (1, 0), (1, -1), (0, -1), (-1, -1))


_CODE_BITS = np.array([1 << bit for bit in range(len(_NEIGHBOURS))], dtype=np.intp)


class _SparseMask:
    """A bool mask held as a zero-padded uint8 image plus the flat indices of its on-pixels.

    The thinning and staircase passes touch only the on-pixels (a ridge is ~1-3 % of its map):
    the 8-neighbour code of each comes from one gather, not from a filter over the whole map.
    """

    def __init__(self, mask: BoolArray) -> None:
        self.shape = mask.shape
        self.padded = np.pad(np.asarray(mask, dtype=np.uint8), 1)
        self.flat = self.padded.reshape(-1)  # a view: writes go to ``padded``
        width = self.padded.shape[1]
        self.offsets = np.array([dr * width + dc for dr, dc in _NEIGHBOURS], dtype=np.intp)
        self.on = np.flatnonzero(self.flat)

    def codes(self) -> npt.NDArray[np.intp]:
        """8-neighbour code (bit i set when neighbour P(i+2) is on) of every on-pixel, [N]."""
        result: npt.NDArray[np.intp] = self.flat[self.on[:, None] + self.offsets[None, :]] @ _CODE_BITS
        return result

    def delete(self, where: BoolArray) -> bool:
        """Switch off the on-pixels selected by ``where`` (bool [N]) at once; True if any."""
        if not where.any():
            return False
        self.flat[self.on[where]] = 0
        self.on = self.on[~where]
        return True

    def mask(self) -> BoolArray:
        return self.padded[1:-1, 1:-1].astype(bool)


# Staircase corners left by Zhang-Suen: (bits that must be on, bits that must be off) per corner.
# E.g. N and E on with S, SW, W off: the pixel only joins N to E, which touch diagonally anyway.
_CORNERS = (
    (0b0000_0101, 0b0111_0000),  # N, E  | S, SW, W
    (0b0001_0100, 0b1100_0001),  # E, S  | W, NW, N
    (0b0101_0000, 0b0000_0111),  # S, W  | N, NE, E
    (0b0100_0001, 0b0001_1100),  # W, N  | E, SE, S
)
_CORNER_LUTS = tuple(
    np.array([(c & on) == on and (c & off) == 0 for c in range(256)], dtype=bool) for on, off in _CORNERS
)


def remove_staircases(mask: BoolArray) -> BoolArray:
    """Delete the corner pixels of 8-connected staircases (4 passes, one per corner), so that a
    line has one pixel per step, as cv2.line draws it; 8-connectivity and end points are kept."""
    sparse = _SparseMask(np.asarray(mask, dtype=bool))
    if sparse.on.size == 0:
        return sparse.mask()
    for lut in _CORNER_LUTS:
        sparse.delete(lut[sparse.codes()])
    return sparse.mask()


def thin(mask: BoolArray, *, max_iterations: int = 100) -> BoolArray:
    """Zhang-Suen thinning of a bool [h, w] mask to 8-connected one-pixel lines (vectorised).

    Each sub-iteration deletes, all at once, the on-pixels its table marks, from the codes of
    the state before it (Zhang & Suen 1984); only the on-pixels are visited.
    """
    sparse = _SparseMask(np.asarray(mask, dtype=bool))
    for _ in range(max_iterations):
        if sparse.on.size == 0:
            break
        changed = sparse.delete(_ZS_LUT1[sparse.codes()])
        changed = sparse.delete(_ZS_LUT2[sparse.codes()]) or changed
        if not changed:
            break
    return sparse.mask()


# --------------------------------------------------------------------------- NMS


def smooth_map(prob: FloatArray, params: DecoderParams) -> FloatArray:
    """Step 1: dilation then erosion (closing) and Gaussian blur of P_o, float32 [h, w]."""
    p: FloatArray = np.nan_to_num(np.asarray(prob, dtype=np.float32), nan=0.0, posinf=1.0, neginf=0.0)
    np.clip(p, 0.0, 1.0, out=p)
    if params.close_kernel_px > 1:
        k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (params.close_kernel_px, params.close_kernel_px))
        p = np.asarray(cv2.morphologyEx(p, cv2.MORPH_CLOSE, k, borderType=cv2.BORDER_REPLICATE), np.float32)
    if params.blur_sigma_px > 0:
        p = np.asarray(
            cv2.GaussianBlur(p, (0, 0), params.blur_sigma_px, borderType=cv2.BORDER_REPLICATE), np.float32
        )
    return p


def _structure_tensor(s: FloatArray, window_sigma_px: float) -> npt.NDArray[np.float32]:
    """G_ρ * (∇s ∇sᵀ) as float32 [h, w, 3] (J_xx, J_yy, J_xy); gradients by cv2.Sobel, one blur."""
    gx = cv2.Sobel(s, cv2.CV_32F, 1, 0, ksize=3, borderType=cv2.BORDER_REPLICATE)
    gy = cv2.Sobel(s, cv2.CV_32F, 0, 1, ksize=3, borderType=cv2.BORDER_REPLICATE)
    products = cv2.merge([gx * gx, gy * gy, gx * gy])
    blurred = cv2.GaussianBlur(products, (0, 0), window_sigma_px, borderType=cv2.BORDER_REPLICATE)
    return np.asarray(blurred, dtype=np.float32).reshape(*s.shape, 3)


def _across_angle(j: npt.NDArray[np.float32]) -> FloatArray:
    """Dominant eigenvector angle of structure tensors [..., 3] (J_xx, J_yy, J_xy), rad, float32."""
    return np.asarray(0.5 * np.arctan2(2.0 * j[..., 2], j[..., 0] - j[..., 1]), dtype=np.float32)


def ridge_orientation(s: FloatArray, window_sigma_px: float) -> FloatArray:
    """Angle (rad, image x right / y down) across the ridge at every pixel, float32 [h, w].

    The dominant eigenvector of the structure tensor G_ρ * (∇s ∇sᵀ) (gradients by cv2.Sobel),
    i.e. the mean direction of the gradients around the pixel, which point across a ridge.
    """
    return _across_angle(_structure_tensor(s, window_sigma_px))


# Across-ridge direction bins of 45°: (d_row, d_col) of the "+" neighbour, and the squared step.
_ACROSS = (((0, 1), 1.0), ((1, 1), 2.0), ((1, 0), 1.0), ((1, -1), 2.0))
_ACROSS_STEP2 = np.array([sq for _, sq in _ACROSS], dtype=np.float32)
_ACROSS_DXDY = np.array([(dc, dr) for (dr, dc), _ in _ACROSS], dtype=np.float32)


def _ACROSS_FLAT_STEP(width: int) -> npt.NDArray[np.intp]:
    """Flat-index steps of the 4 across directions in a map padded by 1 px (width + 2 a row)."""
    return np.array([dr * (width + 2) + dc for (dr, dc), _ in _ACROSS], dtype=np.intp)


def _nms_at(
    s: FloatArray,
    rows: npt.NDArray[np.intp],
    cols: npt.NDArray[np.intp],
    across_rad: FloatArray,
    params: DecoderParams,
) -> tuple[BoolArray, npt.NDArray[np.float32]]:
    """The NMS test of ridge_nms at the pixels (rows, cols) with their across angles.

    Returns (kept bool [N], sub-pixel offset float32 [N, 2] (dx, dy) of the ridge from the pixel
    centre: the vertex of the parabola through the pixel and its two neighbours across the ridge).
    """
    h, w = s.shape
    padded = np.pad(s, 1, mode="edge").reshape(-1)
    centre = (rows + 1) * (w + 2) + (cols + 1)
    bins = np.round(across_rad / np.float32(math.pi / 4)).astype(np.intp) % 4
    step = _ACROSS_FLAT_STEP(w)[bins]
    v = padded[centre]
    n_plus = padded[centre + step]
    n_minus = padded[centre - step]
    eps = np.float32(1e-4)
    is_max = (v >= n_plus) & (v >= n_minus) & ((v > n_plus + eps) | (v > n_minus + eps))
    second = n_plus + n_minus - 2.0 * v
    curvature = second / _ACROSS_STEP2[bins]
    kept: BoolArray = is_max & (curvature <= -params.min_curvature)
    frac = np.where(second < 0, 0.5 * (n_minus - n_plus) / np.where(second < 0, second, -1.0), 0.0)
    frac = np.clip(frac, -0.5, 0.5).astype(np.float32)
    offset = frac[:, None] * _ACROSS_DXDY[bins]
    return kept, offset


def ridge_nms(s: FloatArray, across_rad: FloatArray, params: DecoderParams) -> BoolArray:
    """Step 2: pixels of ``s`` that are maxima across the local ridge direction (Hi-Fi NMS).

    across_rad: direction across the ridge (ridge_orientation), quantised to 4 bins of 45°.
    A pixel is kept when it is >= both neighbours across the ridge and > at least one of them by
    1e-4 (a flat plateau, equal to its neighbours, is not a ridge), lies above
    ``params.threshold``, and the map curves down across it by at least ``params.min_curvature``
    (second difference of the two neighbours, divided by the squared step). Only the pixels
    above the threshold are tested.
    """
    rows, cols = np.nonzero(s > params.threshold)
    out = np.zeros(s.shape, dtype=bool)
    out[rows, cols] = _nms_at(s, rows, cols, across_rad[rows, cols], params)[0]
    return out


def _drop_small_components(mask: BoolArray, min_px: int) -> BoolArray:
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
    if n <= 1:
        return mask
    keep = stats[:, cv2.CC_STAT_AREA] >= min_px
    keep[0] = False
    return np.asarray(keep[labels], dtype=bool)


def _ridge(prob: FloatArray, params: DecoderParams) -> tuple[BoolArray, FloatArray, npt.NDArray[np.float32]]:
    """Steps 1-3: (thin ridge bool [h, w], smoothed map float32 [h, w], sub-pixel offsets
    float32 [h, w, 2] of the ridge from each NMS pixel's centre, 0 elsewhere)."""
    s = smooth_map(prob, params)
    offsets = np.zeros((*s.shape, 2), dtype=np.float32)
    if s.size == 0 or float(s.max()) <= params.threshold:
        return np.zeros(s.shape, dtype=bool), s, offsets
    rows, cols = np.nonzero(s > params.threshold)
    tensor = _structure_tensor(s, params.orientation_sigma_px)
    kept, sub = _nms_at(s, rows, cols, _across_angle(tensor[rows, cols]), params)
    nms = np.zeros(s.shape, dtype=bool)
    nms[rows[kept], cols[kept]] = True
    offsets[rows[kept], cols[kept]] = sub[kept]
    return _drop_small_components(thin(nms), params.min_component_px), s, offsets


def skeleton_pixels(
    prob: FloatArray, params: DecoderParams = DecoderParams()
) -> tuple[BoolArray, FloatArray]:
    """Steps 1-3 at the map's own resolution: bool [h, w] thin ridge pixels of P_o and the
    smoothed map (float32 [h, w])."""
    ridge, s, _ = _ridge(prob, params)
    return ridge, s


# --------------------------------------------------------------------------- centre and leaves


def lines_meeting_point(
    points_xy: npt.NDArray[np.floating],
    directions_xy: npt.NDArray[np.floating],
    weights: npt.NDArray[np.floating],
    *,
    prior_xy: npt.NDArray[np.floating] | None = None,
    prior_weight: float = 0.0,
) -> tuple[npt.NDArray[np.float64], float]:
    """Weighted least-squares point closest to lines (point, direction): (xy [2], spread).

    Minimises Σ w_k ‖(I - d_k d_kᵀ)(c - p_k)‖² + prior_weight·Σw·‖c - prior‖². spread is
    λ_min/λ_max of the lines' normal matrix (0: parallel lines; 1: evenly spread directions);
    the prior decides the direction the lines leave open (e.g. two collinear leaves).
    Empty input -> (nan, 0).
    """
    p = np.asarray(points_xy, dtype=np.float64).reshape(-1, 2)
    d = np.asarray(directions_xy, dtype=np.float64).reshape(-1, 2)
    wt = np.asarray(weights, dtype=np.float64).reshape(-1)
    if len(p) == 0 or float(wt.sum()) <= 0:
        return np.full(2, np.nan), 0.0
    d = d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-12)
    proj = np.eye(2)[None] - d[:, :, None] * d[:, None, :]  # [N, 2, 2]
    a = (wt[:, None, None] * proj).sum(0)
    b = (wt[:, None, None] * proj @ p[:, :, None]).sum(0)[:, 0]
    eig = np.linalg.eigvalsh(a)
    spread = float(eig[0] / eig[1]) if eig[1] > 0 else 0.0
    if prior_xy is not None and prior_weight > 0:
        lam = prior_weight * float(wt.sum())
        a = a + lam * np.eye(2)
        b = b + lam * np.asarray(prior_xy, dtype=np.float64).reshape(2)
    elif spread <= 1e-9:
        return np.full(2, np.nan), spread
    return np.linalg.solve(a, b), spread


def _robust_meeting_point(
    p: npt.NDArray[np.float64],
    d: npt.NDArray[np.float64],
    w: npt.NDArray[np.float64],
    scale_px: float,
    prior_xy: npt.NDArray[np.float64] | None = None,
    prior_weight: float = 0.0,
) -> tuple[npt.NDArray[np.float64], float]:
    """lines_meeting_point refined by 4 rounds of Cauchy re-weighting (scale_px) against outliers."""
    c, spread = lines_meeting_point(p, d, w, prior_xy=prior_xy, prior_weight=prior_weight)
    for _ in range(4):
        if not np.all(np.isfinite(c)):
            break
        normal = np.stack([-d[:, 1], d[:, 0]], axis=1)
        resid = np.abs(((c[None] - p) * normal).sum(1))
        wr = w / (1.0 + (resid / scale_px) ** 2)
        c_new, spread = lines_meeting_point(p, d, wr, prior_xy=prior_xy, prior_weight=prior_weight)
        if not np.all(np.isfinite(c_new)):
            break
        c = c_new
    return c, spread


def _weighted_centroid(s: FloatArray, threshold: float) -> tuple[float, float] | None:
    weights = np.where(s > threshold, s, 0.0).astype(np.float64)
    total = float(weights.sum())
    if total <= 0:
        return None
    rows, cols = np.indices(s.shape)
    return (float((weights * (cols + 0.5)).sum() / total), float((weights * (rows + 0.5)).sum() / total))


@dataclass(frozen=True)
class _Leaf:
    point: npt.NDArray[np.float64]  # a point on the fitted line, map px
    direction: npt.NDArray[np.float64]  # unit, pointing away from the first centre guess
    t_in: float
    t_out: float
    pix_xy: npt.NDArray[np.float64]  # [N, 2] pixel centres, map px
    pix_t: npt.NDArray[np.float64]  # their projection on the line
    p_leaf: float  # median smoothed probability on the leaf (nan unless tips are trimmed)


def _core_point(s: FloatArray) -> npt.NDArray[np.float64]:
    """First centre guess: the deepest point of the region above half the map's peak.

    Leaves overlap at the centre, so the star-shaped region is widest there: the maximum of its
    distance transform (cv2.distanceTransform), averaged over ties, map px.
    """
    region = (s > 0.5 * float(s.max())).astype(np.uint8)
    dist = cv2.distanceTransform(region, cv2.DIST_L2, 5)
    rows, cols = np.nonzero(dist >= float(dist.max()) - 0.5)
    return np.array([cols.mean() + 0.5, rows.mean() + 0.5], dtype=np.float64)


def _angular_groups(
    xy: npt.NDArray[np.float64], w: npt.NDArray[np.float64], c: npt.NDArray[np.float64], params: DecoderParams
) -> list[npt.NDArray[np.int64]]:
    """Split ridge pixels into leaves by their angle around c (indices into xy, one per leaf).

    Pixels within ``centre_disk_px`` of c are left out. A weighted 1° histogram of the angles,
    smoothed circularly (σ 3°), has one peak per leaf; peaks closer than
    ``leaf_separation_deg`` are one leaf; each pixel joins the nearest peak in angle. Fragments of
    one leaf broken by a noisy map so stay one leaf.
    """
    d = xy - c[None]
    r = np.hypot(d[:, 0], d[:, 1])
    out = r > params.centre_disk_px
    idx_out = np.flatnonzero(out)
    if len(idx_out) < params.min_leaf_px:
        return []
    ang_deg = np.degrees(np.arctan2(d[out, 1], d[out, 0])) % 360.0
    hist = np.bincount(np.minimum(ang_deg.astype(np.int64), 359), weights=w[out], minlength=360)
    kern = np.exp(-0.5 * (np.arange(-9, 10) / 3.0) ** 2)
    smooth = np.convolve(np.concatenate([hist[-9:], hist, hist[:9]]), kern, mode="valid")
    half = max(int(params.leaf_separation_deg // 2), 1)
    ring = np.concatenate([smooth[-half:], smooth, smooth[:half]])
    window_max = np.max(np.lib.stride_tricks.sliding_window_view(ring, 2 * half + 1), axis=1)
    peaks = np.flatnonzero((smooth >= window_max) & (smooth > 0))
    if len(peaks) > 1:  # a flat top gives neighbouring equal maxima: keep the first of a run
        keep = np.concatenate([[True], np.diff(peaks) > 1])
        if (peaks[0] == 0 and peaks[-1] == 359) and len(peaks) > 1:
            keep[0] = False
        peaks = peaks[keep] if keep.any() else peaks[:1]
    if len(peaks) == 0:
        return []
    diff = np.abs(((ang_deg[:, None] - (peaks[None, :] + 0.5)) + 180.0) % 360.0 - 180.0)
    nearest = np.argmin(diff, axis=1)
    near_enough = diff[np.arange(len(diff)), nearest] <= params.leaf_separation_deg
    groups = []
    for k in range(len(peaks)):
        members = idx_out[(nearest == k) & near_enough]
        if len(members) >= params.min_leaf_px:
            groups.append(members)
    return groups


def _fit_leaves(
    xy: npt.NDArray[np.float64],
    w: npt.NDArray[np.float64],
    groups: list[npt.NDArray[np.int64]],
    c: npt.NDArray[np.float64],
    *,
    need_p_leaf: bool,
) -> list[_Leaf]:
    """One line per group (cv2.fitLine, Huber), directed away from c; p_leaf only if need_p_leaf."""
    leaves = []
    for idx in groups:
        pts = xy[idx]
        vx, vy, x0, y0 = cv2.fitLine(pts.astype(np.float32), cv2.DIST_HUBER, 0, 0.01, 0.01).ravel()
        direction = np.array([vx, vy], dtype=np.float64)
        point = np.array([x0, y0], dtype=np.float64)
        if float(((pts.mean(0) - c) * direction).sum()) < 0:
            direction = -direction
        t = ((pts - point) * direction).sum(1)
        p_leaf = float(np.median(w[idx])) if need_p_leaf else math.nan
        leaves.append(_Leaf(point, direction, float(t.min()), float(t.max()), pts, t, p_leaf))
    return leaves


_CAUCHY_SCALE_PX = 5.0
"""Residual scale (frame px) of the Cauchy re-weighting of the leaf lines: half a leaf's width."""


def _leaf_centre(
    leaves: list[_Leaf],
    core_xy: npt.NDArray[np.float64],
    shape_hw: tuple[int, int],
    params: DecoderParams,
    map_per_frame_px: float,
) -> npt.NDArray[np.float64] | None:
    """Weighted LS meeting point of the leaf lines (weight: leaf length in px), or None.

    The core point enters as a weak prior (``core_prior_weight``) that only matters along a
    direction the lines leave open (near-parallel leaves). map_per_frame_px: the map's scale
    (map px per frame px), which scales the Cauchy residual scale.
    """
    if len(leaves) < 2:
        return None
    pts = np.stack([lf.point for lf in leaves])
    dirs = np.stack([lf.direction for lf in leaves])
    wts = np.array([max(lf.t_out - lf.t_in, 1.0) for lf in leaves], dtype=np.float64)
    c, spread = _robust_meeting_point(
        pts, dirs, wts, _CAUCHY_SCALE_PX * map_per_frame_px, core_xy, params.core_prior_weight
    )
    if spread < params.min_line_spread:
        return None
    h, w = shape_hw
    m = params.centre_margin_px
    inside = bool(np.all(np.isfinite(c))) and -m <= c[0] <= w + m and -m <= c[1] <= h + m
    return c if inside else None


_BORDER_PX = 2.0
"""A leaf end closer than this to the map's edge (frame px; at least 1 map px on a reduced map)
is taken as cut by the box or frame."""


def _tip_overshoot_px(p_leaf: float, params: DecoderParams) -> float:
    """Length of ridge an NSPM-shaped map keeps beyond a tip: σ_eff·sqrt(2 ln(p_leaf / t))."""
    if params.nspm_sigma_px is None or p_leaf <= params.threshold:
        return 0.0
    sigma_eff = math.hypot(params.nspm_sigma_px, params.blur_sigma_px)
    return sigma_eff * math.sqrt(2.0 * math.log(p_leaf / params.threshold))


def _empty(shape: tuple[int, ...], offset: tuple[int, int], score: float | None) -> DecodedPlant:
    return DecodedPlant(
        skeleton_mask=np.zeros(shape[:2], dtype=bool),
        segments_px=np.zeros((0, 4), dtype=np.float32),
        centre_px=None,
        centre_method="none",
        offset_uv_px=offset,
        score=score,
    )


@dataclass(frozen=True)
class _LeafTrace:
    """One decoded leaf in the coordinates of the map it was found on (continuous px)."""

    pix_xy: npt.NDArray[np.float64]  # [N, 2] its ridge pixels' centres, tip trimmed
    pix_t: npt.NDArray[np.float64]  # [N] their position along the leaf's line
    bridge_xy: npt.NDArray[np.float64] | None  # [2, 2] centre -> inner end along the line, or None


@dataclass(frozen=True)
class _MapDecode:
    """What _decode_map finds, in the coordinates of the map it was given (continuous px)."""

    leaves: list[_LeafTrace]
    segments_xy: npt.NDArray[np.float64]  # [K, 4] (x1, y1, x2, y2), inner end first
    centre_xy: tuple[float, float]
    method: CentreMethod


def _decode_map(prob: FloatArray, params: DecoderParams, map_per_frame_px: float) -> _MapDecode | None:
    """Steps 1-5 on one map whose pixel-valued params are already in its own px; None if empty."""
    ridge, s, sub_xy = _ridge(prob, params)
    centroid = _weighted_centroid(s, params.threshold)
    if centroid is None:
        return None
    h, w = s.shape
    leaves: list[_Leaf] = []
    centre: tuple[float, float] = centroid
    method: CentreMethod = "centroid"
    need_p_leaf = params.nspm_sigma_px is not None
    if ridge.any():
        rows, cols = np.nonzero(ridge)
        xy = np.stack([cols + 0.5, rows + 0.5], axis=1).astype(np.float64)
        if SUBPIX:
            xy += sub_xy[rows, cols]
        wts = s[rows, cols].astype(np.float64)
        core = _core_point(s)
        # Split around the guess, fit, and split once more around the leaves' meeting point.
        leaves = _fit_leaves(xy, wts, _angular_groups(xy, wts, core, params), core, need_p_leaf=need_p_leaf)
        c_new = _leaf_centre(leaves, core, (h, w), params, map_per_frame_px)
        if c_new is not None:
            centre, method = (float(c_new[0]), float(c_new[1])), "segments"
            leaves = _fit_leaves(
                xy, wts, _angular_groups(xy, wts, c_new, params), c_new, need_p_leaf=need_p_leaf
            )

    traces, segments = [], []
    cxy = np.array(centre, dtype=np.float64)
    border_px = max(_BORDER_PX * map_per_frame_px, 1.0) if map_per_frame_px < 1.0 else _BORDER_PX
    for lf in leaves:  # one iteration per leaf (3-8), the pixels of each handled as arrays
        tip = lf.point + lf.t_out * lf.direction
        at_border = min(tip[0], tip[1], w - tip[0], h - tip[1]) < border_px
        # A ridge that runs into the map's border was cut by the box (eq. (3) is 0 outside B_h)
        # or by the frame, not by the Gaussian tail: nothing to trim there.
        overshoot = 0.0 if at_border else _tip_overshoot_px(lf.p_leaf, params)
        overshoot = min(overshoot, 0.5 * (lf.t_out - lf.t_in))
        t_out = lf.t_out - overshoot
        keep = lf.pix_t <= t_out + 1e-6
        t_in = lf.t_in
        bridge = None
        if method == "segments":
            t_c = float(((cxy - lf.point) * lf.direction).sum())
            if t_c < t_in:
                bridge = np.stack([lf.point + t_c * lf.direction, lf.point + t_in * lf.direction])
                t_in = t_c
        traces.append(_LeafTrace(pix_xy=lf.pix_xy[keep], pix_t=lf.pix_t[keep], bridge_xy=bridge))
        p_in = lf.point + t_in * lf.direction
        p_out = lf.point + t_out * lf.direction
        segments.append([p_in[0], p_in[1], p_out[0], p_out[1]])
    return _MapDecode(
        leaves=traces,
        segments_xy=np.asarray(segments, dtype=np.float64).reshape(-1, 4),
        centre_xy=centre,
        method=method,
    )


def _draw_skeleton(found: _MapDecode, shape_hw: tuple[int, int]) -> BoolArray:
    """S_o on the map the leaves were found on: their ridge pixels plus the bridges to the centre."""
    mask = np.zeros(shape_hw, dtype=np.uint8)
    for lf in found.leaves:
        mask[(lf.pix_xy[:, 1] - 0.5).astype(np.int64), (lf.pix_xy[:, 0] - 0.5).astype(np.int64)] = 1
        if lf.bridge_xy is not None:
            _draw_line(mask, lf.bridge_xy[0], lf.bridge_xy[1])
    return remove_staircases(mask.astype(bool))


_TRACE_STEP_PX = float(os.environ.get("TS", "2.0"))
"""Step (reduced-map px) of the polyline that redraws a leaf's ridge at the input's resolution."""


def _draw_skeleton_scaled(
    found: _MapDecode, shape_hw: tuple[int, int], scale_xy: tuple[float, float]
) -> BoolArray:
    """S_o of a reduced map redrawn on the input map (shape_hw), bool; x_in = x_map / s_x, y likewise.

    Each leaf's ridge becomes a 1 px polyline through the mean of its pixels in each step of
    ``_TRACE_STEP_PX`` along the leaf (so it follows a curved leaf, not the pixel staircase of
    the reduced map), broken where the ridge has a gap of more than two steps; the bridge runs
    from the centre to the polyline's first point.
    """
    mask = np.zeros(shape_hw, dtype=np.uint8)
    shift = 4
    to_fixed = np.array([(1 << shift) / scale_xy[0], (1 << shift) / scale_xy[1]])
    half = 0.5 * (1 << shift)
    polylines = []
    for lf in found.leaves:  # per leaf (3-8), its pixels as arrays
        if len(lf.pix_t) == 0:
            continue
        step = np.floor((lf.pix_t - lf.pix_t.min()) / _TRACE_STEP_PX).astype(np.int64)
        count = np.bincount(step)
        used = np.flatnonzero(count)
        mean_xy = np.stack(
            [np.bincount(step, weights=lf.pix_xy[:, k])[used] / count[used] for k in (0, 1)], axis=1
        )
        if lf.bridge_xy is not None:
            used = np.concatenate([[used[0] - 1], used])
            mean_xy = np.concatenate([lf.bridge_xy[:1], mean_xy])
        fixed = np.round(mean_xy * to_fixed - half).astype(np.int32)
        breaks = np.flatnonzero(np.diff(used) > GAP) + 1
        polylines.extend(np.split(fixed, breaks))
    if polylines:
        cv2.polylines(mask, polylines, False, 1, thickness=1, lineType=cv2.LINE_8, shift=shift)
    return remove_staircases(mask.astype(bool))


def reduced_map_shape(shape_hw: tuple[int, int], max_side_px: int | None) -> tuple[int, int]:
    """(h, w) a map of shape_hw is decoded at: its longer side at most max_side_px (None: as is).

    Each side is shape × max_side_px / longer side, rounded, at least 1 px.
    """
    h, w = int(shape_hw[0]), int(shape_hw[1])
    if max_side_px is None or max(h, w) <= max_side_px:
        return h, w
    s = max_side_px / max(h, w)
    return max(1, round(h * s)), max(1, round(w * s))


def _params_at_scale(params: DecoderParams, s: float) -> DecoderParams:
    """params for a map reduced by s (map px per frame px): lengths × s, curvature ÷ s².

    The closing kernel stays odd (centred) and is dropped (1) below 2 map px; pixel counts stay
    >= 1 (components) and >= 2 (leaves, a line needs two points). Angles and probabilities keep.
    """
    return replace(
        params,
        max_map_side_px=None,
        close_kernel_px=max(1, 2 * round((params.close_kernel_px * s - 1.0) / 2.0) + 1),
        blur_sigma_px=params.blur_sigma_px * s,
        orientation_sigma_px=params.orientation_sigma_px * s,
        min_curvature=params.min_curvature / (s * s),
        min_component_px=max(1, round(params.min_component_px * s)),
        centre_disk_px=params.centre_disk_px * s,
        min_leaf_px=max(2, round(params.min_leaf_px * s)),
        centre_margin_px=params.centre_margin_px * s,
        nspm_sigma_px=None if params.nspm_sigma_px is None else params.nspm_sigma_px * s,
    )


def decode_instance(
    prob: FloatArray,
    *,
    params: DecoderParams = DecoderParams(),
    offset_uv_px: tuple[int, int] = (0, 0),
    score: float | None = None,
) -> DecodedPlant:
    """Decode one plant's probability map P_o (float [h, w] in [0, 1], box resolution), III-B.4.

    offset_uv_px: the frame pixel of the map's top-left pixel (the pasted box's integer origin).
    A map longer than ``params.max_map_side_px`` is first reduced with cv2.INTER_AREA to
    ``reduced_map_shape`` and decoded with the pixel-valued params scaled to it
    (``_params_at_scale``); segments and centre map back exactly (x / s_x, y / s_y, continuous
    px, then the offset) and the skeleton is redrawn at the input's resolution, so the result
    has the input's shape and frame coordinates either way.
    An empty or all-below-threshold map gives an empty skeleton, no segments and centre None.
    NaN probabilities count as 0.
    """
    arr = np.asarray(prob)
    if arr.ndim != 2:
        raise ValueError(f"decode_instance: prob must be a 2-D [h, w] map, got shape {arr.shape}")
    offset = (int(offset_uv_px[0]), int(offset_uv_px[1]))
    if arr.size == 0:
        return _empty(arr.shape, offset, score)
    h, w = arr.shape
    work = arr.astype(np.float32, copy=False)
    hs, ws = reduced_map_shape((h, w), params.max_map_side_px)
    scale_xy = (ws / w, hs / h)
    if (hs, ws) == (h, w):
        found = _decode_map(work, params, 1.0)
    else:
        work = np.nan_to_num(work, nan=0.0, posinf=1.0, neginf=0.0)  # INTER_AREA spreads a NaN
        small = np.asarray(cv2.resize(work, (ws, hs), interpolation=cv2.INTER_AREA), dtype=np.float32)
        s = max(hs, ws) / max(h, w)
        found = _decode_map(small, _params_at_scale(params, s), s)
    if found is None:
        return _empty(arr.shape, offset, score)
    if (hs, ws) == (h, w):
        skel = _draw_skeleton(found, (h, w))
        seg, (cx, cy) = found.segments_xy, found.centre_xy
    else:
        skel = _draw_skeleton_scaled(found, (h, w), scale_xy)
        seg = found.segments_xy / np.array([scale_xy[0], scale_xy[1], scale_xy[0], scale_xy[1]])
        cx, cy = found.centre_xy[0] / scale_xy[0], found.centre_xy[1] / scale_xy[1]
    seg = seg + np.array([offset[0], offset[1], offset[0], offset[1]], dtype=np.float64)
    mean_prob = (
        float(np.clip(np.nan_to_num(arr[skel].astype(np.float64)), 0, 1).mean()) if skel.any() else 0.0
    )
    return DecodedPlant(
        skeleton_mask=skel,
        segments_px=seg.astype(np.float32).reshape(-1, 4),
        centre_px=(cx + offset[0], cy + offset[1]),
        centre_method=found.method,
        offset_uv_px=offset,
        mean_prob=mean_prob,
        score=score,
    )


def _draw_line(
    mask: npt.NDArray[np.uint8], a_xy: npt.NDArray[np.float64], b_xy: npt.NDArray[np.float64]
) -> None:
    """1 px 8-connected line between two map points (pixel centres at +0.5), sub-pixel exact."""
    shift = 4
    scale = float(1 << shift)
    pa = (round((a_xy[0] - 0.5) * scale), round((a_xy[1] - 0.5) * scale))
    pb = (round((b_xy[0] - 0.5) * scale), round((b_xy[1] - 0.5) * scale))
    cv2.line(mask, pa, pb, 1, thickness=1, lineType=cv2.LINE_8, shift=shift)


def decode_frame(
    probs: Sequence[FloatArray],
    offsets_uv_px: Sequence[tuple[int, int]],
    *,
    params: DecoderParams = DecoderParams(),
    scores: Sequence[float] | None = None,
) -> list[DecodedPlant]:
    """decode_instance for every instance of a frame (maps at box resolution, their box origins)."""
    if len(probs) != len(offsets_uv_px):
        raise ValueError(f"decode_frame: {len(probs)} maps but {len(offsets_uv_px)} offsets")
    if scores is not None and len(scores) != len(probs):
        raise ValueError(f"decode_frame: {len(probs)} maps but {len(scores)} scores")
    return [
        decode_instance(p, params=params, offset_uv_px=o, score=None if scores is None else float(scores[i]))
        for i, (p, o) in enumerate(zip(probs, offsets_uv_px, strict=True))
    ]


def box_map_from_roi(
    roi_prob: FloatArray, box_xyxy_px: Sequence[float], frame_hw: tuple[int, int]
) -> tuple[FloatArray, tuple[int, int]]:
    """Resize a RoI map (e.g. float [28, 28]) to its box in the frame: (map [h, w], offset (u, v)).

    The box is widened to whole pixels and clipped to the frame; the part of the RoI outside the
    frame is cut off, so a plant at the border gets the visible part of its map. Bilinear, like
    torchvision's paste_masks_in_image. An empty box gives a [0, 0] map.
    """
    x0f, y0f, x1f, y1f = (float(c) for c in box_xyxy_px)
    fh, fw = frame_hw
    bx0, by0 = math.floor(x0f), math.floor(y0f)
    bx1, by1 = math.ceil(x1f), math.ceil(y1f)
    bw, bh = bx1 - bx0, by1 - by0
    roi = np.asarray(roi_prob, dtype=np.float32)
    if bw <= 0 or bh <= 0 or roi.size == 0:
        return np.zeros((0, 0), dtype=np.float32), (max(bx0, 0), max(by0, 0))
    full = cv2.resize(roi, (bw, bh), interpolation=cv2.INTER_LINEAR)
    cx0, cy0 = max(bx0, 0), max(by0, 0)
    cx1, cy1 = min(bx1, fw), min(by1, fh)
    if cx1 <= cx0 or cy1 <= cy0:
        return np.zeros((0, 0), dtype=np.float32), (cx0, cy0)
    crop = full[cy0 - by0 : cy1 - by0, cx0 - bx0 : cx1 - bx0]
    return np.ascontiguousarray(crop, dtype=np.float32), (cx0, cy0)
