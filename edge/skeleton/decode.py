"""The decoder's entry points: one map (``decode_instance``, at a reduced resolution when it is
large), one frame (``decode_frame``), and the RoI-to-box paste the edge does before
(``box_map_from_roi``); the skeleton mask is drawn back at the input's resolution here."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

import cv2
import numpy as np
import numpy.typing as npt

from edge.skeleton.leaves import (
    BORDER_PX,
    blurred_peak,
    core_point,
    fit_leaves,
    leaf_centre,
    tip_overshoot_px,
    weighted_centroid,
)
from edge.skeleton.params import (
    BoolArray,
    CentreMethod,
    DecodedPlant,
    DecoderParams,
    F64Array,
    FloatArray,
    IntArray,
)
from edge.skeleton.ridges import ridge_of_map
from edge.skeleton.thinning import remove_staircases


def _empty(
    shape: tuple[int, ...], offset: tuple[int, int], score: float | None, head_px: tuple[float, float] | None
) -> DecodedPlant:
    return DecodedPlant(
        skeleton_mask=np.zeros(shape[:2], dtype=bool),
        segments_px=np.zeros((0, 4), dtype=np.float32),
        centre_px=head_px,
        centre_method="none" if head_px is None else "head",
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
    ridge, s, sub_xy = ridge_of_map(prob, params)
    centroid = weighted_centroid(s, params.threshold)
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
        core = core_point(s)
        # Split around the guess, fit, and split once more around the leaves' meeting point.
        leaves = fit_leaves(xy, wts, core, params)
        c_new = leaf_centre(leaves, core, (h, w), params, map_per_frame_px)
        if c_new is not None:
            centre, method = (float(c_new[0]), float(c_new[1])), "segments"
            leaves = fit_leaves(xy, wts, c_new, params)
            # The blurred peak (a blur of the map) only where the centroid already disagrees.
            if (
                params.centre_peak_sigma_px is not None
                and math.dist(centre, centroid) > params.centre_agree_px
            ):
                peak = blurred_peak(s, params.centre_peak_sigma_px)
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
    border_px = BORDER_PX if map_per_frame_px >= 1.0 else max(BORDER_PX * map_per_frame_px, 1.0)
    at_border = (
        np.minimum(np.minimum(tip[:, 0], tip[:, 1]), np.minimum(w - tip[:, 0], h - tip[:, 1])) < border_px
    )
    # A ridge that runs into the map's border was cut by the box (eq. (3) is 0 outside B_h)
    # or by the frame, not by the Gaussian tail: nothing to trim there.
    overshoot = np.zeros(leaves.n)
    if params.nspm_sigma_px is not None:
        p_leaf = np.array([np.median(wts[leaves.labels == k]) for k in range(leaves.n)])  # per leaf
        overshoot = np.where(at_border, 0.0, tip_overshoot_px(p_leaf, params))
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
    centre_px: tuple[float, float] | None = None,
) -> DecodedPlant:
    """Decode one plant's probability map P_o (float [h, w] in [0, 1], box resolution), III-B.4.

    offset_uv_px: the frame pixel of the map's top-left pixel (the pasted box's integer origin).
    centre_px: the plant centre from the model's centre head (frame px), if it has one: it is
    the plant's centre (``centre_method`` "head"), even where the map is empty; the skeleton is
    decoded as without it.
    A map longer than ``params.max_map_side_px`` is reduced with cv2.INTER_AREA to
    ``reduced_map_shape`` and decoded with ``params_at_scale``; its segments and centre map
    back exactly (x / s_x, y / s_y in continuous px, then the offset) and its skeleton is redrawn
    at the input's resolution (_draw_skeleton_scaled), so the result has the input's shape and
    frame coordinates either way.
    An empty or all-below-threshold map gives an empty skeleton, no segments and centre None
    (the head's centre, if given).
    NaN probabilities count as 0.
    """
    arr = np.asarray(prob)
    if arr.ndim != 2:
        raise ValueError(f"decode_instance: prob must be a 2-D [h, w] map, got shape {arr.shape}")
    offset = (int(offset_uv_px[0]), int(offset_uv_px[1]))
    head = None
    if centre_px is not None and all(math.isfinite(c) for c in centre_px):
        head = (float(centre_px[0]), float(centre_px[1]))
    if arr.size == 0:
        return _empty(arr.shape, offset, score, head)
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
        return _empty(arr.shape, offset, score, head)
    scale_xy = (ws / w, hs / h)
    skel = _draw_skeleton(found, (h, w)) if native else _draw_skeleton_scaled(found, (h, w), scale_xy)
    to_frame = np.array([1 / scale_xy[0], 1 / scale_xy[1], 1 / scale_xy[0], 1 / scale_xy[1]])
    seg = found.segments_xy * to_frame + np.array([offset[0], offset[1], offset[0], offset[1]])
    centre = (found.centre_xy[0] / scale_xy[0] + offset[0], found.centre_xy[1] / scale_xy[1] + offset[1])
    method = found.method
    if head is not None:
        centre, method = head, "head"
    mean_prob = (
        float(np.clip(np.nan_to_num(arr[skel].astype(np.float64)), 0, 1).mean()) if skel.any() else 0.0
    )
    return DecodedPlant(
        skeleton_mask=skel,
        segments_px=seg.astype(np.float32).reshape(-1, 4),
        centre_px=centre,
        centre_method=method,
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
