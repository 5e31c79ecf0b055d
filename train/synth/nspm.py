"""Nutsedge skeleton-based probabilistic map (NSPM), paper III-B.1, eq. (3)-(4).

Normalisation (eq. (3) is only "proportional to"): each Gaussian is multiplied by σ√(2π), so a
single leaf gives exactly 1 on its midrib and exp(-d²/2σ²) at distance d; the sum over a plant's
segments is clipped to [0, 1]. Why: the KL loss of eq. (6) compares P_S with a per-pixel Bernoulli
probability, which must lie in [0, 1], and a midrib pixel is the most certain nutsedge pixel there
is (probability 1), whatever the leaf count. Outside the plant's box B_h the map is 0 (eq. (3)).
Where the boxes of two plants overlap, the image-level map (eq. (4)) takes the larger value.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float32]

DEFAULT_SIGMA_PX = 12.0
"""σ of eq. (3); the paper sets 12 px from its template statistics (section IV-A.2)."""


def point_segment_distance_px(
    points_uv: npt.NDArray[np.floating], segments_px: npt.NDArray[np.floating]
) -> npt.NDArray[np.float32]:
    """d((u,v), l_k) of eq. (3): distance from every point to every segment's nearest point.

    points_uv: [P, 2] (u, v) in pixels; segments_px: [K, 4] rows (u1, v1, u2, v2).
    Returns float32 [P, K]. A zero-length segment is a point.
    """
    pts = np.asarray(points_uv, dtype=np.float32).reshape(-1, 2)
    seg = np.asarray(segments_px, dtype=np.float32).reshape(-1, 4)
    if len(seg) == 0 or len(pts) == 0:
        return np.zeros((len(pts), len(seg)), dtype=np.float32)
    a = seg[None, :, 0:2]
    ab = seg[None, :, 2:4] - seg[None, :, 0:2]
    ap = pts[:, None, :] - a
    len2 = np.maximum((ab * ab).sum(-1), 1e-12)
    t = np.clip((ap * ab).sum(-1) / len2, 0.0, 1.0)
    nearest = a + t[..., None] * ab
    return np.sqrt(((pts[:, None, :] - nearest) ** 2).sum(-1)).astype(np.float32)


def nspm_box(
    segments_px: npt.NDArray[np.floating],
    box_xyxy_px: tuple[int, int, int, int],
    sigma_px: float = DEFAULT_SIGMA_PX,
) -> FloatArray:
    """p_S of eq. (3) for one plant over its box only: float32 [y1-y0, x1-x0] in [0, 1].

    box_xyxy_px: integer pixel box (x0, y0, x1, y1), x1/y1 exclusive. Pixel (u, v) is sampled
    at its centre (u + 0.5, v + 0.5), the convention of the segment coordinates.
    """
    if sigma_px <= 0:
        raise ValueError(f"sigma_px must be > 0, got {sigma_px}")
    x0, y0, x1, y1 = (int(c) for c in box_xyxy_px)
    w, h = max(x1 - x0, 0), max(y1 - y0, 0)
    seg = np.asarray(segments_px, dtype=np.float32).reshape(-1, 4)
    out = np.zeros((h, w), dtype=np.float32)
    if w == 0 or h == 0 or len(seg) == 0:
        return out
    # Separable per segment: distance to a segment needs the pixel grid, done in one broadcast.
    us = np.arange(x0, x1, dtype=np.float32) + 0.5
    vs = np.arange(y0, y1, dtype=np.float32) + 0.5
    inv2s2 = np.float32(-0.5 / (sigma_px * sigma_px))
    for u1, v1, u2, v2 in seg:
        abu, abv = u2 - u1, v2 - v1
        len2 = max(float(abu * abu + abv * abv), 1e-12)
        apu = (us - u1)[None, :]
        apv = (vs - v1)[:, None]
        t = np.clip((apu * abu + apv * abv) / len2, 0.0, 1.0)
        du = apu - t * abu
        dv = apv - t * abv
        out += np.exp((du * du + dv * dv) * inv2s2)
    np.clip(out, 0.0, 1.0, out=out)
    return out


def nspm_image(
    skeletons_px: list[npt.NDArray[np.floating]],
    boxes_xyxy_px: npt.NDArray[np.floating],
    shape_hw: tuple[int, int],
    sigma_px: float = DEFAULT_SIGMA_PX,
) -> FloatArray:
    """P_S of eq. (4) for a whole image: float32 [H, W], 0 outside every B_h.

    skeletons_px: one [K_i, 4] segment array per plant; boxes_xyxy_px: [N, 4] (x0, y0, x1, y1)
    in pixels (fractional boxes are widened to whole pixels and clipped to the image).
    """
    h, w = shape_hw
    out = np.zeros((h, w), dtype=np.float32)
    boxes = np.asarray(boxes_xyxy_px, dtype=np.float64).reshape(-1, 4)
    if len(boxes) != len(skeletons_px):
        raise ValueError(f"{len(skeletons_px)} skeletons but {len(boxes)} boxes")
    for seg, box in zip(skeletons_px, boxes, strict=True):
        x0, y0 = max(int(np.floor(box[0])), 0), max(int(np.floor(box[1])), 0)
        x1, y1 = min(int(np.ceil(box[2])), w), min(int(np.ceil(box[3])), h)
        if x1 <= x0 or y1 <= y0:
            continue
        patch = nspm_box(seg, (x0, y0, x1, y1), sigma_px)
        np.maximum(out[y0:y1, x0:x1], patch, out=out[y0:y1, x0:x1])
    return out


def fit_sigma_half_normal(distances_px: npt.NDArray[np.floating]) -> float:
    """σ of eq. (3) from the distance-to-skeleton of template mask pixels (section III-B.1).

    The paper fits a half-normal to the histogram of d((u,v), l_k); the maximum-likelihood
    half-normal scale is sqrt(mean(d²)), which is what this returns.
    """
    d = np.asarray(distances_px, dtype=np.float64).ravel()
    if d.size == 0:
        raise ValueError("no distances to fit σ to (are the templates' masks empty?)")
    if np.any(d < 0) or not np.all(np.isfinite(d)):
        raise ValueError("distances must be finite and >= 0")
    return float(np.sqrt(np.mean(d * d)))


def mask_skeleton_distances_px(
    mask: npt.NDArray[np.bool_], segments_px: npt.NDArray[np.floating]
) -> FloatArray:
    """Distance from every mask pixel (centre) to the nearest skeleton segment: float32 [P]."""
    vs, us = np.nonzero(mask)
    pts = np.stack([us + 0.5, vs + 0.5], axis=1)
    seg = np.asarray(segments_px, dtype=np.float32).reshape(-1, 4)
    if len(seg) == 0 or len(pts) == 0:
        return np.zeros(0, dtype=np.float32)
    out = np.full(len(pts), np.inf, dtype=np.float32)
    chunk = 65536
    for i in range(0, len(pts), chunk):
        out[i : i + chunk] = point_segment_distance_px(pts[i : i + chunk], seg).min(axis=1)
    return out
