"""Stratified random sampling of raw images by lighting (paper III-A.1).

The material library is cut from a small subset (5 % by default) of the raw images, sampled so
that each lighting condition is represented in proportion to the raw set: images are put into
``n_strata`` brightness strata (equal-width bins of their mean HSV value between the darkest and
the brightest image: lighting conditions, not quantiles, which would make every stratum the same
size and the stratification moot), and each stratum contributes
``fraction`` of its images (largest-remainder rounding, at least one image overall).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np


def brightness_strata(brightness: Sequence[float], n_strata: int) -> np.ndarray:
    """Stratum index (0 = darkest) of every image: equal-width brightness bins."""
    b = np.asarray(brightness, np.float64)
    if len(b) == 0:
        return np.zeros(0, int)
    if n_strata < 1:
        raise ValueError(f"n_strata must be >= 1, got {n_strata}")
    edges = np.linspace(b.min(), b.max(), n_strata + 1)[1:-1]
    return np.searchsorted(edges, b, side="right")


def stratified_sample(
    brightness: Sequence[float], *, fraction: float = 0.05, n_strata: int = 4, seed: int = 0
) -> list[int]:
    """Indices of the sampled images, sorted; reproducible by seed."""
    if not 0 < fraction <= 1:
        raise ValueError(f"fraction must be in (0, 1], got {fraction}")
    strata = brightness_strata(brightness, n_strata)
    n = len(strata)
    if n == 0:
        return []
    total = max(1, int(round(fraction * n)))
    ids, counts = np.unique(strata, return_counts=True)
    quota = counts * total / n
    take = np.floor(quota).astype(int)
    for k in np.argsort(-(quota - take))[: total - int(take.sum())]:
        take[k] += 1
    rng = np.random.default_rng(seed)
    chosen: list[int] = []
    for sid, k in zip(ids, take, strict=True):
        members = np.flatnonzero(strata == sid)
        chosen.extend(int(i) for i in rng.choice(members, size=min(int(k), len(members)), replace=False))
    return sorted(chosen)
