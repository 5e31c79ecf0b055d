"""Image- and set-level figures, paper IV-B eq. (11)-(12) and IV-C (r_d, r_a, r_FP, r_FN).

Degenerate cases return NaN (never 0 or 1, which would read as a real score); the JSON table
writes NaN as null. Each function says when.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt


@dataclass(frozen=True, kw_only=True)
class Weighted:
    """A per-image figure of eq. (11)/(12) two ways.

    normalised: Σ (|S_h| / c_IS) · x, the skeleton-size-weighted mean the text describes
        ("an average B_h's r_IoU in an image weighted by skeleton size"); the value reported.
    literal: (1 / n_b) Σ (|S_h| / c_IS) · x, the formula as printed. Its weights already sum to
        1, so the extra 1/n_b divides the weighted mean by the box count: an image with 10
        perfect plants scores 0.1. Reported beside the default, never instead of it.
    """

    normalised: float
    literal: float
    n_b: int


def size_weighted(values: npt.NDArray[np.floating], skeleton_sizes_px: npt.NDArray[np.floating]) -> Weighted:
    """r_S-IoU (eq. (11)) or C_Ss (eq. (12)) of one image from its B_h's values and |S_h|.

    values: r_IoU or C_s of every human box B_h of the image (a box the model missed counts 0;
    NaN counts 0). No B_h, or c_IS = 0: NaN (the image has no skeleton labels, it is not in D_t_S).
    """
    x = np.nan_to_num(np.asarray(values, dtype=np.float64).reshape(-1), nan=0.0)
    s = np.asarray(skeleton_sizes_px, dtype=np.float64).reshape(-1)
    if len(x) != len(s):
        raise ValueError(f"{len(x)} values but {len(s)} skeleton sizes")
    n_b = len(x)
    c = float(s.sum())
    if n_b == 0 or c <= 0:
        return Weighted(normalised=math.nan, literal=math.nan, n_b=n_b)
    mean = float((s / c * x).sum())
    return Weighted(normalised=mean, literal=mean / n_b, n_b=n_b)


def mean_over_images(per_image: Sequence[float]) -> tuple[float, int]:
    """r̄_IoU / C̄_s of eq. (11)/(12): the mean over the images of D_t_S, i.e. those whose value
    is not NaN. Returns (mean, n_t_S); no such image: (NaN, 0)."""
    v = np.asarray(per_image, dtype=np.float64).reshape(-1)
    v = v[np.isfinite(v)]
    return (float(v.mean()), len(v)) if len(v) else (math.nan, 0)


@dataclass(frozen=True, kw_only=True)
class DensityCounts:
    """The counts of r_d (IV-C): c_a nutsedge pixels inside the union of output boxes, c_o that
    union's pixel count, c_s all nutsedge pixels, c_I the image's pixel count."""

    c_a: int
    c_o: int
    c_s: int
    c_i: int

    def __add__(self, other: DensityCounts) -> DensityCounts:
        return DensityCounts(
            c_a=self.c_a + other.c_a,
            c_o=self.c_o + other.c_o,
            c_s=self.c_s + other.c_s,
            c_i=self.c_i + other.c_i,
        )


def density_counts(
    nutsedge_mask: npt.NDArray[np.bool_], boxes_o_xyxy_px: npt.NDArray[np.floating]
) -> DensityCounts:
    """Counts of r_d for one image. nutsedge_mask: bool [H, W] (from the labels: I_S, or true
    masks); boxes are widened to whole pixels and clipped to the image."""
    m = np.asarray(nutsedge_mask, dtype=bool)
    h, w = m.shape
    cover = np.zeros((h, w), dtype=bool)
    for x0, y0, x1, y1 in np.asarray(boxes_o_xyxy_px, dtype=np.float64).reshape(-1, 4):
        c0, r0 = max(math.floor(x0), 0), max(math.floor(y0), 0)
        c1, r1 = min(math.ceil(x1), w), min(math.ceil(y1), h)
        if c1 > c0 and r1 > r0:
            cover[r0:r1, c0:c1] = True
    return DensityCounts(
        c_a=int(np.count_nonzero(m & cover)),
        c_o=int(np.count_nonzero(cover)),
        c_s=int(np.count_nonzero(m)),
        c_i=h * w,
    )


def density_ratio(counts: DensityCounts) -> float:
    """r_d = (c_a / c_o) / (c_s / c_I) (IV-C). No output boxes (c_o = 0) or no nutsedge
    (c_s = 0): NaN. Over a set, pass the summed counts (a pooled ratio)."""
    if counts.c_o == 0 or counts.c_s == 0 or counts.c_i == 0:
        return math.nan
    return (counts.c_a / counts.c_o) / (counts.c_s / counts.c_i)


@dataclass(frozen=True, kw_only=True)
class AgreementRates:
    """r_a, r_FP, r_FN of IV-C from the set sizes; N_d = R_a ∪ B^o_FN ∪ B^h_FN (disjoint)."""

    n_d: int
    r_a: float
    r_fp: float
    r_fn: float


def agreement_rates(*, n_consistent: int, n_o_fp: int, n_o_fn: int, n_h_fn: int) -> AgreementRates:
    """r_a = |R_a| / |N_d|, r_FP = |B^o_FP| / |N_d ∪ B^o_FP|, r_FN = |B^o_FN| / |N_d|.

    Empty N_d: r_a and r_FN NaN; empty N_d ∪ B^o_FP: r_FP NaN as well.
    """
    if min(n_consistent, n_o_fp, n_o_fn, n_h_fn) < 0:
        raise ValueError("set sizes must be >= 0")
    n_d = n_consistent + n_o_fn + n_h_fn
    r_a = n_consistent / n_d if n_d else math.nan
    r_fn = n_o_fn / n_d if n_d else math.nan
    r_fp = n_o_fp / (n_d + n_o_fp) if n_d + n_o_fp else math.nan
    return AgreementRates(n_d=n_d, r_a=r_a, r_fp=r_fp, r_fn=r_fn)
