"""Skeleton similarity C_s, paper III-C.1, eq. (9)-(10).

C_s = |{(u, v) ∈ S_o | d_{S_h}(u, v) <= d}| / |S_h|, with d_{S_h} the distance to the nearest
pixel of S_h (eq. (9)). Both skeletons are *pixel sets*: a skeleton given as line segments
(the labels, or the decoder's fitted leaves) is rasterised with ``cv2.line``, 1 px thick,
8-connected, at sub-pixel precision (pixel (u, v) is the point (u + 0.5, v + 0.5), the
convention of the segment coordinates), so |S_h| is its pixel count. A mask-shaped S_o
(``DecodedPlant.skeleton_mask``) is taken pixel by pixel.

C_s is not clipped to 1: it is the literal eq. (10), and an S_o with more pixels near S_h than
S_h has (a doubled ridge) scores above 1. Swapping the arguments gives the "other way" figure
(how much of S_o the labels explain).
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import numpy.typing as npt

DEFAULT_D_PX = 5.0
"""d of eq. (10); the paper gives no value. 5 px is half a nutsedge leaf's width (7-13 px at
1200×800 from 0.5 m): a decoded pixel still on the labelled leaf counts."""

_SHIFT = 4  # cv2.line fixed-point bits: 1/16 px


def rasterise_segments(segments_px: npt.NDArray[np.floating]) -> npt.NDArray[np.int32]:
    """Pixels (u, v) int32 [N, 2] (unique, frame px) of line segments [K, 4] drawn by cv2.line."""
    seg = np.asarray(segments_px, dtype=np.float64).reshape(-1, 4)
    seg = seg[np.all(np.isfinite(seg), axis=1)]
    if len(seg) == 0:
        return np.zeros((0, 2), dtype=np.int32)
    pts = seg.reshape(-1, 2)
    u0, v0 = math.floor(pts[:, 0].min()) - 1, math.floor(pts[:, 1].min()) - 1
    u1, v1 = math.ceil(pts[:, 0].max()) + 2, math.ceil(pts[:, 1].max()) + 2
    canvas = np.zeros((v1 - v0, u1 - u0), dtype=np.uint8)
    scale = float(1 << _SHIFT)
    for a_u, a_v, b_u, b_v in seg:
        pa = (round((a_u - 0.5 - u0) * scale), round((a_v - 0.5 - v0) * scale))
        pb = (round((b_u - 0.5 - u0) * scale), round((b_v - 0.5 - v0) * scale))
        cv2.line(canvas, pa, pb, 1, thickness=1, lineType=cv2.LINE_8, shift=_SHIFT)
    rows, cols = np.nonzero(canvas)
    return np.stack([cols + u0, rows + v0], axis=1).astype(np.int32)


def mask_pixels(mask: npt.NDArray[np.bool_], offset_uv_px: tuple[int, int] = (0, 0)) -> npt.NDArray[np.int32]:
    """Pixels (u, v) int32 [N, 2] in frame px of a bool mask whose top-left is offset_uv_px."""
    rows, cols = np.nonzero(np.asarray(mask, dtype=bool))
    return np.stack([cols + offset_uv_px[0], rows + offset_uv_px[1]], axis=1).astype(np.int32)


def as_pixels(
    skeleton: npt.NDArray[np.generic], offset_uv_px: tuple[int, int] = (0, 0)
) -> npt.NDArray[np.int32]:
    """Pixel set of a skeleton given as segments [K, 4], pixels [N, 2] (u, v) or a bool mask [h, w]."""
    arr = np.asarray(skeleton)
    if arr.dtype == bool:
        return mask_pixels(arr, offset_uv_px)
    if arr.ndim == 2 and arr.shape[1] == 4:
        return rasterise_segments(arr)
    if arr.size == 0:
        return np.zeros((0, 2), dtype=np.int32)
    if arr.ndim == 2 and arr.shape[1] == 2:
        return np.unique(np.floor(arr).astype(np.int32), axis=0)
    raise ValueError(
        f"a skeleton must be segments [K, 4], pixels [N, 2] or a bool mask, got {arr.dtype} {arr.shape}"
    )


def nearest_distance_px(
    points_uv: npt.NDArray[np.integer], targets_uv: npt.NDArray[np.integer]
) -> npt.NDArray[np.float32]:
    """d_{S_h} of eq. (9): distance from each pixel to the nearest target pixel, float32 [N].

    Exact Euclidean distance via cv2.distanceTransform over the pixels' bounding region. No
    targets: +inf.
    """
    p = np.asarray(points_uv, dtype=np.int64).reshape(-1, 2)
    q = np.asarray(targets_uv, dtype=np.int64).reshape(-1, 2)
    if len(p) == 0:
        return np.zeros(0, dtype=np.float32)
    if len(q) == 0:
        return np.full(len(p), np.inf, dtype=np.float32)
    both = np.concatenate([p, q])
    u0, v0 = both.min(0)
    u1, v1 = both.max(0) + 1
    canvas = np.ones((int(v1 - v0), int(u1 - u0)), dtype=np.uint8)
    canvas[q[:, 1] - v0, q[:, 0] - u0] = 0
    dist = cv2.distanceTransform(canvas, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    return np.asarray(dist[p[:, 1] - v0, p[:, 0] - u0], dtype=np.float32)


def skeleton_similarity(
    s_o: npt.NDArray[np.generic],
    s_h: npt.NDArray[np.generic],
    d_px: float = DEFAULT_D_PX,
    *,
    s_o_offset_uv_px: tuple[int, int] = (0, 0),
) -> float:
    """C_s of eq. (10). s_o / s_h: segments [K, 4], pixels [N, 2] or bool mask (see as_pixels).

    Degenerate cases: empty S_h -> NaN (eq. (10) divides by |S_h| = 0; the label has no
    skeleton); empty S_o with a non-empty S_h -> 0.
    """
    po = as_pixels(s_o, s_o_offset_uv_px)
    ph = as_pixels(s_h)
    if len(ph) == 0:
        return math.nan
    if len(po) == 0:
        return 0.0
    close = nearest_distance_px(po, ph) <= d_px
    return int(np.count_nonzero(close)) / len(ph)


def skeleton_size_px(s_h: npt.NDArray[np.generic]) -> int:
    """|S_h| in pixels (the weight of eq. (11)-(12))."""
    return len(as_pixels(s_h))
