"""Plants with known skeletons and model-like maps, for checking the decoder and the metrics.

A plant is 3-8 leaf segments radiating from a centre (paper III-A: S is a cluster of line
segments, one per leaf midrib); its map is the NSPM of eq. (3) over its box, optionally degraded
to look like a model's output (lower peak, multiplicative blotches, additive noise).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

from train.synth.nspm import DEFAULT_SIGMA_PX, nspm_box

FloatArray = npt.NDArray[np.float32]


@dataclass(frozen=True, kw_only=True)
class SyntheticPlant:
    """segments_px: float32 [K, 4] (u1, v1, u2, v2), each from the centre to a leaf tip, frame px.

    box_xyxy_px: integer box (x0, y0, x1, y1), x1/y1 exclusive, clipped to the frame.
    """

    segments_px: FloatArray
    centre_px: tuple[float, float]
    box_xyxy_px: tuple[int, int, int, int]


def plant_box(
    segments_px: npt.NDArray[np.floating], *, pad_px: float, frame_hw: tuple[int, int] | None = None
) -> tuple[int, int, int, int]:
    """Integer box around the segments widened by pad_px (the leaves' half width), clipped."""
    seg = np.asarray(segments_px, dtype=np.float64).reshape(-1, 2)
    x0, y0 = math.floor(seg[:, 0].min() - pad_px), math.floor(seg[:, 1].min() - pad_px)
    x1, y1 = math.ceil(seg[:, 0].max() + pad_px), math.ceil(seg[:, 1].max() + pad_px)
    if frame_hw is not None:
        x0, y0 = max(x0, 0), max(y0, 0)
        x1, y1 = min(x1, frame_hw[1]), min(y1, frame_hw[0])
    return (x0, y0, x1, y1)


def star(centre: tuple[float, float], angles_deg: list[float], lengths: list[float]) -> SyntheticPlant:
    """A plant whose leaves leave ``centre`` (frame px) at ``angles_deg`` with ``lengths`` (px)."""
    cu, cv = centre
    seg = np.array(
        [
            [cu, cv, cu + ln * math.cos(math.radians(a)), cv + ln * math.sin(math.radians(a))]
            for a, ln in zip(angles_deg, lengths, strict=True)
        ],
        dtype=np.float32,
    )
    return SyntheticPlant(segments_px=seg, centre_px=centre, box_xyxy_px=plant_box(seg, pad_px=6.0))


def random_plant(
    rng: np.random.Generator,
    *,
    centre_px: tuple[float, float],
    n_leaves: tuple[int, int] = (3, 8),
    length_px: tuple[float, float] = (40.0, 150.0),
    min_separation_deg: float = 25.0,
    pad_px: float = 6.0,
    frame_hw: tuple[int, int] | None = None,
) -> SyntheticPlant:
    """3-8 leaves at random angles at least min_separation_deg apart, lengths uniform in length_px.

    Leaves closer than ~25° merge into one ridge of the σ = 12 px NSPM over most of their length,
    so no decoder can tell them apart; real nutsedge leaves fan out (a 3-ranked rosette).
    """
    k = int(rng.integers(n_leaves[0], n_leaves[1] + 1))
    min_sep = math.radians(min_separation_deg)
    if k * min_sep >= 2 * math.pi:
        raise ValueError(f"{k} leaves cannot be {min_separation_deg}° apart")
    # Angles with guaranteed gaps: spread the slack at random over the k gaps.
    slack = 2 * math.pi - k * min_sep
    gaps = rng.dirichlet(np.ones(k)) * slack + min_sep
    angles = float(rng.uniform(0, 2 * math.pi)) + np.concatenate([[0.0], np.cumsum(gaps[:-1])])
    lengths = rng.uniform(length_px[0], length_px[1], size=k)
    cu, cv = centre_px
    seg = np.stack(
        [np.full(k, cu), np.full(k, cv), cu + lengths * np.cos(angles), cv + lengths * np.sin(angles)], axis=1
    ).astype(np.float32)
    return SyntheticPlant(
        segments_px=seg,
        centre_px=(float(cu), float(cv)),
        box_xyxy_px=plant_box(seg, pad_px=pad_px, frame_hw=frame_hw),
    )


def plant_map(plant: SyntheticPlant, sigma_px: float = DEFAULT_SIGMA_PX) -> FloatArray:
    """The plant's NSPM over its box (eq. (3)), float32 [y1-y0, x1-x0]."""
    return nspm_box(plant.segments_px, plant.box_xyxy_px, sigma_px)


def degrade_map(
    prob: FloatArray,
    rng: np.random.Generator,
    *,
    peak: float = 0.7,
    blotch_depth: float = 0.4,
    noise_std: float = 0.05,
    roi_px: int = 28,
    pixel_noise_std: float = 0.0,
) -> FloatArray:
    """A model-like version of an NSPM over a box, float32 in [0, 1], same shape.

    What a Mask R-CNN mask head gives: the map at RoI resolution (roi_px × roi_px, 28 in
    torchvision), with its peak lowered to ``peak``, multiplied by random blotches in
    [1 - blotch_depth, 1] and with Gaussian noise of ``noise_std`` added *per RoI cell*, then
    pasted back at box resolution bilinearly. ``pixel_noise_std`` adds per-pixel noise on top (a
    harsher case than any up-sampled map).
    """
    p = np.asarray(prob, dtype=np.float32)
    if p.size == 0:
        return p.copy()
    h, w = p.shape
    roi = cv2.resize(p, (roi_px, roi_px), interpolation=cv2.INTER_AREA)
    blotch = 1.0 - blotch_depth * rng.random((roi_px, roi_px), dtype=np.float32)
    noise = rng.normal(0.0, noise_std, size=(roi_px, roi_px)).astype(np.float32)
    roi = np.clip(roi * peak * blotch + noise, 0.0, 1.0)
    out = cv2.resize(roi, (w, h), interpolation=cv2.INTER_LINEAR)
    if pixel_noise_std > 0:
        out = out + rng.normal(0.0, pixel_noise_std, size=(h, w)).astype(np.float32)
    return np.clip(out, 0.0, 1.0).astype(np.float32)
