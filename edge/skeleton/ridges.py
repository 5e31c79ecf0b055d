"""Steps 1-3 of the decoder: the smoothed map, the direction across its ridges (structure tensor),
non-maximum suppression across them, and the thinned ridge pixels (``skeleton_pixels``)."""

from __future__ import annotations

import math

import cv2
import numpy as np

from edge.skeleton.params import BoolArray, DecoderParams, FloatArray, IntArray
from edge.skeleton.thinning import thin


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
    keep: BoolArray = np.asarray(stats[:, cv2.CC_STAT_AREA] >= min_px, dtype=np.bool_)
    keep[0] = False
    return np.asarray(keep[np.asarray(labels, np.intp)], dtype=np.bool_)


def ridge_of_map(prob: FloatArray, params: DecoderParams) -> tuple[BoolArray, FloatArray, FloatArray]:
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
    ridge, s, _ = ridge_of_map(prob, params)
    return ridge, s
