"""Skeleton decoder, paper III-B.4: P_o of one plant -> skeleton pixels S_o, leaf segments, centre.

Steps (all array operations with OpenCV / numpy; no per-pixel Python loops):

0. Resolution: a map whose longer side exceeds ``max_map_side_px`` is reduced (cv2.INTER_AREA)
   and decoded with its pixel-valued parameters scaled to it; the model's map carries no more
   detail than its 28×28 RoI cells, so decoding it at box resolution (150-300 px) only costs.
1. Pre-processing: morphological dilation then erosion (a closing) and a Gaussian blur, which
   smooth the model's probability map P_o (III-B.4).
2. Non-maximum-suppression skeleton selection as in Hi-Fi: the direction across the ridge
   comes from the structure tensor of the smoothed map (cv2.Sobel, one cv2.GaussianBlur); a
   pixel above ``threshold`` survives when it is a maximum across the ridge (direction
   quantised to 4, compared with its two neighbours by gathers) and the map really curves down
   across it (a plateau is no ridge). The parabola through the three gives the ridge's sub-pixel
   position across it.
3. Thinning to one-pixel 8-connected lines (vectorised Zhang-Suen over the on-pixels only, with
   a 256-entry look-up table; ``cv2.ximgproc`` is not in opencv-python-headless), removal of
   tiny components, and of staircase corners (so a line has one pixel per step, like the
   labels drawn by cv2.line).
4. Leaves: a first centre guess is the deepest point of the map's star-shaped core; the ridge
   pixels outside a disk around it are split into leaves by their angle around it, and every
   leaf gets a line (Huber-weighted least squares, all leaves at once) clipped to its pixels'
   extent. The plant centre (the spray target) is the weighted least-squares meeting point of
   the leaf lines, refined with Cauchy weights; the leaves are then split and fitted once more
   around it. With fewer than two leaves, near-parallel leaves, or a point far outside the map,
   the centre falls back to the probability-weighted centroid of the map (``centre_method``).
5. Tips: the ridge stops at a leaf's tip (optionally trimmed, see ``nspm_sigma_px``). Inner
   ends: near the centre the leaves' Gaussians add up to a plateau (clipped at 1) that has no
   ridge, so each leaf is extended along its line to the centre, and those bridges are drawn
   into the skeleton mask, which is then connected through the centre.

Coordinates: pixel (col, row) of a map is the point (col + 0.5, row + 0.5) of that map, the
convention of the labels' segments (train/synth/nspm.py); ``offset_uv_px`` (the map's top-left
pixel in the frame) turns map coordinates into frame coordinates (u, v) px. A reduced map's
continuous coordinates are the input's times (s_x, s_y) = (reduced w / w, reduced h / h)
exactly, which is how cv2.resize places pixel centres.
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
F64Array = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.intp]
CentreMethod = Literal["median", "segments", "centroid", "none"]

DEFAULT_NSPM_SIGMA_PX = 12.0
"""σ of the NSPM the model was trained on (eq. (3), paper IV-A.2); the model file carries it."""

DEFAULT_MAX_MAP_SIDE_PX = 80
"""Default of DecoderParams.max_map_side_px (see there)."""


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
        On a map reduced below 0.4× (see max_map_side_px) it is < 2 px and dropped: the
        INTER_AREA reduction has averaged the seams away already.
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
    centre_peak_sigma_px: 8.0 — a check on the leaves' least-squares meeting point: where it is
        more than ``centre_agree_px`` from both the peak of the map blurred with this σ (where
        the leaves overlap, a trained map is densest) and the weighted centroid, the centre is
        the per-coordinate median of the three; None keeps the meeting point alone. Each fails
        differently on a trained model's maps (a leaf missed or fused skews the meeting point;
        a bright leaf pulls the peak; an uneven rosette, the centroid). Edge model at step
        1600, a fresh synthetic set (lib-test, image seed 3000, 60 images, 418 plants found):
        meeting point alone p50 / p95 14.8 / 77.9 px, peak 11.0 / 104, centroid 23.2 / 55.6,
        median always 13.0 / 51.4, this rule (15 px) 13.3 / 51.4. σ 8 px ≈ a leaf's width.
    centre_agree_px: 15.0 — see centre_peak_sigma_px; on clean maps the three agree within a few
        px and the exact meeting point stands (p95 was the same for 10-20 px).
    max_map_side_px: 80 — a map whose longer side is longer is reduced (cv2.INTER_AREA, the mean
        over each reduced pixel's footprint, so no aliasing) to this longer side, decoded with
        the parameters above scaled to it, and mapped back to frame px; None decodes at box
        resolution. The map holds no more detail than its 28×28 RoI cells: at 80 px a 300 px
        box keeps 2.9 px a cell and the NSPM's σ = 12 px stays >= 3.2 px, a ridge that NMS and
        the sub-pixel fit still resolve. In benchmarks/bench_decoder.py (200 plants a set, this
        2-core CPU) caps of 64-128 px all kept the centre error within ~0.2 px (p50) of box
        resolution; 80 px decoded a 10-plant frame in ~23 ms against ~55-65 ms at box
        resolution, and is the smallest cap that keeps σ >= 3 px for 300 px boxes; 64 px was
        ~10 % faster but failed tests/edge/test_skeleton*.py's known skeletons (C_s < 0.95).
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
    centre_peak_sigma_px: float | None = 8.0
    centre_agree_px: float = 15.0
    max_map_side_px: int | None = DEFAULT_MAX_MAP_SIDE_PX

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
            "centre_peak_sigma_px": self.centre_peak_sigma_px is None or self.centre_peak_sigma_px > 0,
            "centre_agree_px": self.centre_agree_px >= 0,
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


def _zhang_suen_luts() -> tuple[BoolArray, BoolArray]:
    """Deletion tables of the two Zhang-Suen sub-iterations over the 8-neighbour code.

    Bit i of the code is neighbour P(i+2) of Zhang & Suen (1984): P2 = north, then clockwise.
    A pixel needs B >= 3 on neighbours to go (Lü & Wang 1986), not Zhang-Suen's B >= 2: with
    B >= 2 a 2 px thick diagonal line, which NMS with 4 direction bins leaves where a ridge runs
    between two bins, loses its two end pixels every iteration until nothing is left of it.
    """
    lut1 = np.zeros(256, dtype=bool)
    lut2 = np.zeros(256, dtype=bool)
    for code in range(256):  # 256 table entries built once at import, not a per-pixel loop
        p = [(code >> i) & 1 for i in range(8)]  # p[0]=P2 ... p[7]=P9
        b = sum(p)
        a = sum(1 for i in range(8) if p[i] == 0 and p[(i + 1) % 8] == 1)
        if not (3 <= b <= 6 and a == 1):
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
        self.padded = np.pad(np.asarray(mask, dtype=np.uint8), 1)
        self.flat = self.padded.reshape(-1)  # a view: writes go to ``padded``
        width = self.padded.shape[1]
        self.offsets = np.array([dr * width + dc for dr, dc in _NEIGHBOURS], dtype=np.intp)
        self.on = np.flatnonzero(self.flat)

    def codes(self) -> IntArray:
        """8-neighbour code (bit i set when neighbour P(i+2) is on) of every on-pixel, [N]."""
        result: IntArray = self.flat[self.on[:, None] + self.offsets[None, :]] @ _CODE_BITS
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
    """Zhang-Suen thinning (B >= 3, see _zhang_suen_luts) of a bool [h, w] mask to 8-connected
    lines, vectorised: each sub-iteration deletes at once the on-pixels its table marks, from
    the codes of the state before it; only the on-pixels are visited.

    Lines are one pixel wide except a 2 px thick diagonal, which B >= 3 keeps whole (its corner
    pixels go in remove_staircases, applied to the decoder's final mask; removing them here
    instead moved the benchmark's clean-map centres by +0.1 px p50).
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


def _structure_tensor(s: FloatArray, window_sigma_px: float) -> FloatArray:
    """G_ρ * (∇s ∇sᵀ) as float32 [h, w, 3] (J_xx, J_yy, J_xy); gradients by cv2.Sobel, one blur."""
    gx = cv2.Sobel(s, cv2.CV_32F, 1, 0, ksize=3, borderType=cv2.BORDER_REPLICATE)
    gy = cv2.Sobel(s, cv2.CV_32F, 0, 1, ksize=3, borderType=cv2.BORDER_REPLICATE)
    products = cv2.merge([gx * gx, gy * gy, gx * gy])
    blurred = cv2.GaussianBlur(products, (0, 0), window_sigma_px, borderType=cv2.BORDER_REPLICATE)
    return np.asarray(blurred, dtype=np.float32).reshape(*s.shape, 3)


def _across_angle(j: FloatArray) -> FloatArray:
    """Dominant eigenvector angle of structure tensors [..., 3] (J_xx, J_yy, J_xy), rad, float32."""
    return np.asarray(0.5 * np.arctan2(2.0 * j[..., 2], j[..., 0] - j[..., 1]), dtype=np.float32)


def ridge_orientation(s: FloatArray, window_sigma_px: float) -> FloatArray:
    """Angle (rad, image x right / y down) across the ridge at every pixel, float32 [h, w].

    The dominant eigenvector of the structure tensor G_ρ * (∇s ∇sᵀ) (gradients by cv2.Sobel),
    i.e. the mean direction of the gradients around the pixel, which point across a ridge.
    Unlike the Hessian, this direction is right at a leaf's tip and at the end of the NSPM's
    flat midrib (there the map falls off along the leaf, so NMS along the leaf drops it).
    """
    return _across_angle(_structure_tensor(s, window_sigma_px))


# Across-ridge direction bins of 45°: (d_row, d_col) of the "+" neighbour, and the squared step.
_ACROSS = (((0, 1), 1.0), ((1, 1), 2.0), ((1, 0), 1.0), ((1, -1), 2.0))
_ACROSS_STEP2 = np.array([sq for _, sq in _ACROSS], dtype=np.float32)
_ACROSS_DXDY = np.array([(dc, dr) for (dr, dc), _ in _ACROSS], dtype=np.float32)


def _nms_at(
    s: FloatArray, rows: IntArray, cols: IntArray, across_rad: FloatArray, params: DecoderParams
) -> tuple[BoolArray, FloatArray]:
    """The NMS test of ridge_nms at the pixels (rows, cols), given their across angles.

    Returns (kept bool [N], offset float32 [N, 2]): offset is (dx, dy) px from the pixel centre
    to the vertex of the parabola through the pixel and its two neighbours across the ridge, the
    ridge's sub-pixel position (|offset| <= half a step).
    """
    w = s.shape[1]
    padded = np.pad(s, 1, mode="edge").reshape(-1)
    centre = (rows + 1) * (w + 2) + (cols + 1)
    bins = np.round(across_rad / np.float32(math.pi / 4)).astype(np.intp) % 4
    step = np.array([dr * (w + 2) + dc for (dr, dc), _ in _ACROSS], dtype=np.intp)[bins]
    v = padded[centre]
    n_plus = padded[centre + step]
    n_minus = padded[centre - step]
    eps = np.float32(1e-4)
    is_max = (v >= n_plus) & (v >= n_minus) & ((v > n_plus + eps) | (v > n_minus + eps))
    second = n_plus + n_minus - 2.0 * v  # < 0 across a ridge
    kept: BoolArray = is_max & (second / _ACROSS_STEP2[bins] <= -params.min_curvature)
    frac = 0.5 * (n_minus - n_plus) / np.where(second < 0, second, np.float32(-np.inf))
    offset = (np.clip(frac, -0.5, 0.5)[:, None] * _ACROSS_DXDY[bins]).astype(np.float32)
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


def _ridge(prob: FloatArray, params: DecoderParams) -> tuple[BoolArray, FloatArray, FloatArray]:
    """Steps 1-3: (thin ridge bool [h, w], smoothed map float32 [h, w], sub-pixel offsets
    float32 [h, w, 2] (dx, dy) of the ridge from each NMS pixel's centre, 0 elsewhere)."""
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
    """Steps 1-3 at the map's own resolution (no max_map_side_px): bool [h, w] thin ridge
    pixels of P_o and the smoothed map (float32 [h, w])."""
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


def _weighted_centroid(s: FloatArray, threshold: float) -> tuple[float, float] | None:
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


def _blurred_peak(s: FloatArray, sigma_px: float) -> tuple[float, float]:
    """The maximum of the map blurred with ``sigma_px`` (map px, pixel centre)."""
    blurred = cv2.GaussianBlur(s, (0, 0), sigma_px)
    row, col = np.unravel_index(int(np.argmax(blurred)), blurred.shape)
    return (float(col) + 0.5, float(row) + 0.5)


def _core_point(s: FloatArray) -> F64Array:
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


def _fit_leaves(xy: F64Array, w: F64Array, c: F64Array, params: DecoderParams) -> _Leaves:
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


def _leaf_centre(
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


_BORDER_PX = 2.0
"""A leaf end closer than this to the map's edge (frame px; at least 1 px of a reduced map) is
taken as cut by the box or frame."""


def _tip_overshoot_px(p_leaf: F64Array, params: DecoderParams) -> F64Array:
    """Length of ridge an NSPM-shaped map keeps beyond a tip: σ_eff·sqrt(2 ln(p_leaf / t)), [K]."""
    if params.nspm_sigma_px is None:
        return np.zeros(len(p_leaf))
    sigma_eff = math.hypot(params.nspm_sigma_px, params.blur_sigma_px)
    ratio = np.maximum(p_leaf / params.threshold, 1.0)
    result: F64Array = sigma_eff * np.sqrt(2.0 * np.log(ratio))
    return result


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
class _MapDecode:
    """What _decode_map finds, in the coordinates of the map it was given (continuous px)."""

    pix_rc: IntArray  # [N, 2] (row, col) of the ridge pixels
    pix_xy: F64Array  # [N, 2] their sub-pixel ridge positions
    pix_leaf: IntArray  # [N] leaf of each, -1 for none or trimmed off the tip
    pix_t: F64Array  # [N] position along its leaf (from the leaf's t_in)
    bridges_xy: F64Array  # [B, 2, 2] centre -> inner end of the leaves that do not reach it
    bridge_leaf: IntArray  # [B] the leaf of each bridge
    segments_xy: F64Array  # [K, 4] (x1, y1, x2, y2), inner end first
    centre_xy: tuple[float, float]
    method: CentreMethod


def _decode_map(prob: FloatArray, params: DecoderParams, map_per_frame_px: float) -> _MapDecode | None:
    """Steps 1-5 on one map whose pixel-valued params are in its own px; None if empty.

    map_per_frame_px: the map's scale (1 at box resolution), for the internal px constants.
    """
    ridge, s, sub_xy = _ridge(prob, params)
    centroid = _weighted_centroid(s, params.threshold)
    if centroid is None:
        return None
    h, w = s.shape
    rows, cols = np.nonzero(ridge)
    xy = (np.stack([cols + 0.5, rows + 0.5], axis=1) + sub_xy[rows, cols]).astype(np.float64)
    wts = s[rows, cols].astype(np.float64)
    centre: tuple[float, float] = centroid
    method: CentreMethod = "centroid"
    leaves = None
    if len(rows):
        core = _core_point(s)
        # Split around the guess, fit, and split once more around the leaves' meeting point.
        leaves = _fit_leaves(xy, wts, core, params)
        c_new = _leaf_centre(leaves, core, (h, w), params, map_per_frame_px)
        if c_new is not None:
            centre, method = (float(c_new[0]), float(c_new[1])), "segments"
            leaves = _fit_leaves(xy, wts, c_new, params)
            # The blurred peak (a blur of the map) only where the centroid already disagrees.
            if (
                params.centre_peak_sigma_px is not None
                and math.dist(centre, centroid) > params.centre_agree_px
            ):
                peak = _blurred_peak(s, params.centre_peak_sigma_px)
                if math.dist(centre, peak) > params.centre_agree_px:
                    med = np.median(np.array([centre, peak, centroid]), axis=0)
                    centre, method = (float(med[0]), float(med[1])), "median"
    empty_bridges = np.zeros((0, 2, 2))
    pix_rc = np.stack([rows, cols], axis=1)
    if leaves is None or leaves.n == 0:
        return _MapDecode(
            pix_rc=pix_rc,
            pix_xy=xy,
            pix_leaf=np.full(len(rows), -1, dtype=np.intp),
            pix_t=np.zeros(len(rows)),
            bridges_xy=empty_bridges,
            bridge_leaf=np.zeros(0, dtype=np.intp),
            segments_xy=np.zeros((0, 4)),
            centre_xy=centre,
            method=method,
        )
    pt, dr = leaves.point, leaves.direction
    tip = pt + leaves.t_out[:, None] * dr
    border_px = _BORDER_PX if map_per_frame_px >= 1.0 else max(_BORDER_PX * map_per_frame_px, 1.0)
    at_border = (
        np.minimum(np.minimum(tip[:, 0], tip[:, 1]), np.minimum(w - tip[:, 0], h - tip[:, 1])) < border_px
    )
    # A ridge that runs into the map's border was cut by the box (eq. (3) is 0 outside B_h)
    # or by the frame, not by the Gaussian tail: nothing to trim there.
    overshoot = np.zeros(leaves.n)
    if params.nspm_sigma_px is not None:
        p_leaf = np.array([np.median(wts[leaves.labels == k]) for k in range(leaves.n)])  # per leaf
        overshoot = np.where(at_border, 0.0, _tip_overshoot_px(p_leaf, params))
    t_out = leaves.t_out - np.minimum(overshoot, 0.5 * (leaves.t_out - leaves.t_in))
    lab = leaves.labels
    kept = (lab >= 0) & (leaves.pix_t <= t_out[np.maximum(lab, 0)] + 1e-6)
    t_in = leaves.t_in
    bridged = np.zeros(leaves.n, dtype=bool)
    if method in ("segments", "median"):
        t_c = ((np.asarray(centre)[None] - pt) * dr).sum(1)
        bridged = t_c < t_in
        t_in = np.where(bridged, t_c, t_in)
    p_in = pt + t_in[:, None] * dr
    p_out = pt + t_out[:, None] * dr
    bridge_end = pt[bridged] + leaves.t_in[bridged, None] * dr[bridged]
    return _MapDecode(
        pix_rc=pix_rc,
        pix_xy=xy,
        pix_leaf=np.where(kept, lab, -1),
        pix_t=leaves.pix_t - leaves.t_in[np.maximum(lab, 0)],
        bridges_xy=np.stack([p_in[bridged], bridge_end], axis=1),
        bridge_leaf=np.flatnonzero(bridged),
        segments_xy=np.concatenate([p_in, p_out], axis=1),
        centre_xy=centre,
        method=method,
    )


_SHIFT = 4
"""Fixed-point bits of the cv2 drawing calls (1/16 px)."""


def _draw_skeleton(found: _MapDecode, shape_hw: tuple[int, int]) -> BoolArray:
    """S_o on the map the leaves were found on: their ridge pixels plus the bridges to the centre."""
    mask = np.zeros(shape_hw, dtype=np.uint8)
    rc = found.pix_rc[found.pix_leaf >= 0]
    mask[rc[:, 0], rc[:, 1]] = 1
    if len(found.bridges_xy):
        fixed = np.round((found.bridges_xy - 0.5) * (1 << _SHIFT)).astype(np.int32)
        cv2.polylines(mask, list(fixed), False, 1, thickness=1, lineType=cv2.LINE_8, shift=_SHIFT)
    return remove_staircases(mask.astype(bool))


_TRACE_STEP_PX = 3.0
"""Step (reduced-map px) of the polyline that redraws a leaf's ridge at the input's resolution:
3 px (~9 frame px at 80 px for 240) averages the reduced map's pixel staircase away and still
follows a curved leaf; 2 px, or the sub-pixel ridge positions, drew wigglier lines with more
pixels than the truth (C_s the other way 0.94 instead of 0.96 on test_skeleton's plant)."""


def _draw_skeleton_scaled(
    found: _MapDecode, shape_hw: tuple[int, int], scale_xy: tuple[float, float]
) -> BoolArray:
    """S_o of a reduced map redrawn on the input map (bool shape_hw); x_in = x_map / s_x, y alike.

    Each leaf's ridge becomes a 1 px polyline through the mean centre of its ridge pixels in
    each step of ``_TRACE_STEP_PX`` along the leaf (so it follows a curved leaf, not
    the reduced map's pixel staircase), broken where a step has no ridge pixel (a gap in the
    ridge stays a gap); a bridge runs from the centre to its leaf's first point. One
    cv2.polylines call for all leaves.
    """
    mask = np.zeros(shape_hw, dtype=np.uint8)
    on = found.pix_leaf >= 0
    if not on.any():
        return mask.astype(bool)
    leaf = found.pix_leaf[on]
    step = np.floor(found.pix_t[on] / _TRACE_STEP_PX).astype(np.intp) + 1  # 0: the bridge's start
    xy = found.pix_rc[on][:, ::-1] + 0.5  # pixel centres: steadier than the sub-pixel positions here
    if len(found.bridge_leaf):  # a bridge's start point is step 0 of its leaf
        leaf = np.concatenate([found.bridge_leaf, leaf])
        step = np.concatenate([np.zeros(len(found.bridge_leaf), dtype=np.intp), step])
        xy = np.concatenate([found.bridges_xy[:, 0], xy])
    n_steps = int(step.max()) + 1
    key = leaf * n_steps + step
    count = np.bincount(key)
    used = np.flatnonzero(count)
    sums = np.stack([np.bincount(key, xy[:, 0])[used], np.bincount(key, xy[:, 1])[used]], axis=1)
    mean_xy = sums / count[used, None]
    scale = np.array([scale_xy[0], scale_xy[1]])
    fixed = np.round((mean_xy / scale - 0.5) * (1 << _SHIFT)).astype(np.int32)
    dots = np.clip(fixed >> _SHIFT, 0, [shape_hw[1] - 1, shape_hw[0] - 1])
    mask[dots[:, 1], dots[:, 0]] = 1  # one-point runs too, which cv2.polylines leaves out
    used_leaf, used_step = used // n_steps, used % n_steps
    breaks = np.flatnonzero((np.diff(used_leaf) != 0) | (np.diff(used_step) > 1)) + 1
    runs = [run for run in np.split(fixed, breaks) if len(run) > 1]
    if runs:
        cv2.polylines(mask, runs, False, 1, thickness=1, lineType=cv2.LINE_8, shift=_SHIFT)
    return remove_staircases(mask.astype(bool))


def reduced_map_shape(shape_hw: tuple[int, int], max_side_px: int | None) -> tuple[int, int]:
    """(h, w) a map of shape_hw is decoded at: its longer side at most max_side_px (None: as is).

    Each side is multiplied by max_side_px / longer side and rounded, at least 1 px.
    """
    h, w = int(shape_hw[0]), int(shape_hw[1])
    if max_side_px is None or max(h, w) <= max_side_px:
        return h, w
    s = max_side_px / max(h, w)
    return max(1, round(h * s)), max(1, round(w * s))


def params_at_scale(params: DecoderParams, s: float) -> DecoderParams:
    """params for a map reduced by s (map px per frame px): lengths × s, curvature ÷ s².

    The closing kernel stays odd (centred) and is 1 (no closing) below 2 map px; pixel counts
    stay >= 1 (components) and >= 2 (leaves: a line needs two points). Angles, probabilities
    and weights are kept; max_map_side_px becomes None (the result decodes as it is).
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
        centre_peak_sigma_px=None if params.centre_peak_sigma_px is None else params.centre_peak_sigma_px * s,
        centre_agree_px=params.centre_agree_px * s,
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
    A map longer than ``params.max_map_side_px`` is reduced with cv2.INTER_AREA to
    ``reduced_map_shape`` and decoded with ``params_at_scale``; its segments and centre map
    back exactly (x / s_x, y / s_y in continuous px, then the offset) and its skeleton is redrawn
    at the input's resolution (_draw_skeleton_scaled), so the result has the input's shape and
    frame coordinates either way.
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
    hs, ws = reduced_map_shape((h, w), params.max_map_side_px)
    native = (hs, ws) == (h, w)
    if native:
        found = _decode_map(arr.astype(np.float32, copy=False), params, 1.0)
    else:
        clean = arr.astype(np.float32)  # a copy: NaN -> 0 and clipping to [0, 1] as smooth_map does,
        cv2.patchNaNs(clean, 0.0)  # before INTER_AREA could spread a NaN over a reduced pixel
        np.clip(clean, 0.0, 1.0, out=clean)
        small = np.asarray(cv2.resize(clean, (ws, hs), interpolation=cv2.INTER_AREA), dtype=np.float32)
        s = max(hs, ws) / max(h, w)
        found = _decode_map(small, params_at_scale(params, s), s)
    if found is None:
        return _empty(arr.shape, offset, score)
    scale_xy = (ws / w, hs / h)
    skel = _draw_skeleton(found, (h, w)) if native else _draw_skeleton_scaled(found, (h, w), scale_xy)
    to_frame = np.array([1 / scale_xy[0], 1 / scale_xy[1], 1 / scale_xy[0], 1 / scale_xy[1]])
    seg = found.segments_xy * to_frame + np.array([offset[0], offset[1], offset[0], offset[1]])
    centre = (found.centre_xy[0] / scale_xy[0] + offset[0], found.centre_xy[1] / scale_xy[1] + offset[1])
    mean_prob = (
        float(np.clip(np.nan_to_num(arr[skel].astype(np.float64)), 0, 1).mean()) if skel.any() else 0.0
    )
    return DecodedPlant(
        skeleton_mask=skel,
        segments_px=seg.astype(np.float32).reshape(-1, 4),
        centre_px=centre,
        centre_method=found.method,
        offset_uv_px=offset,
        mean_prob=mean_prob,
        score=score,
    )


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

    Only the visible part is ever computed: a box that reaches far outside the frame (a model
    that outputs a 1e9 px box) costs no more than one the size of the frame (issue 13; the full
    box used to be resized first, then cut: 7 GB for a 22 000 px box).
    """
    x0f, y0f, x1f, y1f = (float(c) for c in box_xyxy_px)
    fh, fw = frame_hw
    if not all(math.isfinite(c) for c in (x0f, y0f, x1f, y1f)):
        raise ValueError(f"box_xyxy_px must be finite, got {tuple(box_xyxy_px)}")
    bx0, by0 = math.floor(x0f), math.floor(y0f)
    bx1, by1 = math.ceil(x1f), math.ceil(y1f)
    bw, bh = bx1 - bx0, by1 - by0
    roi = np.asarray(roi_prob, dtype=np.float32)
    if bw <= 0 or bh <= 0 or roi.size == 0:
        return np.zeros((0, 0), dtype=np.float32), (min(max(bx0, 0), fw), min(max(by0, 0), fh))
    cx0, cy0 = max(bx0, 0), max(by0, 0)
    cx1, cy1 = min(bx1, fw), min(by1, fh)
    if cx1 <= cx0 or cy1 <= cy0:
        return np.zeros((0, 0), dtype=np.float32), (min(cx0, fw), min(cy0, fh))
    if (cx0, cy0, cx1, cy1) == (bx0, by0, bx1, by1):  # inside the frame: one resize
        full = cv2.resize(roi, (bw, bh), interpolation=cv2.INTER_LINEAR)
        return np.ascontiguousarray(full, dtype=np.float32), (cx0, cy0)
    rows = _linear_taps(roi.shape[0], bh, cy0 - by0, cy1 - by0)
    cols = _linear_taps(roi.shape[1], bw, cx0 - bx0, cx1 - bx0)
    tall = roi[rows[0]] * (1 - rows[2])[:, None] + roi[rows[1]] * rows[2][:, None]  # [h, M]
    crop = tall[:, cols[0]] * (1 - cols[2])[None, :] + tall[:, cols[1]] * cols[2][None, :]
    return np.ascontiguousarray(crop, dtype=np.float32), (cx0, cy0)


def _linear_taps(
    src_len: int, dst_len: int, start: int, stop: int
) -> tuple[npt.NDArray[np.intp], npt.NDArray[np.intp], npt.NDArray[np.float32]]:
    """Source taps (low, high) and weights of high for destination pixels ``start:stop`` of a
    bilinear resize from ``src_len`` to ``dst_len`` px (cv2.resize's INTER_LINEAR half-pixel
    rule, edges clamped), so a cut of the resized map is computed without the rest of it."""
    scale = src_len / dst_len
    x = (np.arange(start, stop, dtype=np.float64) + 0.5) * scale - 0.5
    x = np.clip(x, 0.0, src_len - 1)
    lo = np.floor(x).astype(np.intp)
    hi = np.minimum(lo + 1, src_len - 1)
    return lo, hi, (x - lo).astype(np.float32)
