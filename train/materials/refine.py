"""Refine a coarse labelled polygon to the plant it outlines (issue 12: templates fit to paste).

A polygon drawn around a plant carries the soil or turf between its leaves; pasted, that soil
brings a halo from its source photo, a shortcut the detector learns instead of the plant. Inside
the polygon, plant pixels are the greener ones: the excess-green index ExG = 2g - r - b on
chromatic coordinates (r = R / (R + G + B), ...; Woebbecke et al. 1995) split by Otsu's threshold
into two classes; the plant is the class unlike the ground just outside the polygon. The refined mask is polygon ∧ (ExG > t), cleaned by a 3×3 opening and
closing. The refinement is rejected, and the polygon kept, when the two Otsu classes are too
alike (no green plant on a distinct background) or when it keeps too little of the polygon;
the report says which, per template.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import cv2
import numpy as np
import numpy.typing as npt

MIN_SEPARATION = 0.06
"""Minimum ExG difference between the Otsu classes' means for a plant to stand out."""
MIN_KEPT_FRACTION = 0.15
"""A refinement that keeps less of the polygon than this has found a leaf's shadow, not a plant."""


@dataclass(frozen=True)
class Refinement:
    method: str
    """"exg-otsu" (alpha = refined mask) or "polygon" (refinement rejected, alpha = polygon)."""
    polygon_px: int
    mask_px: int
    threshold: float
    separation: float
    reason: str = ""

    @property
    def kept_fraction(self) -> float:
        return self.mask_px / self.polygon_px if self.polygon_px else 0.0

    def to_json(self) -> dict[str, float | int | str]:
        d: dict[str, float | int | str] = {
            k: (round(v, 4) if isinstance(v, float) else v) for k, v in asdict(self).items()
        }
        d["kept_fraction"] = round(self.kept_fraction, 4)
        return d


def excess_green(rgb: npt.NDArray[np.uint8]) -> npt.NDArray[np.float32]:
    """ExG = 2g - r - b on chromatic coordinates, in [-1, 2]; 0 where the pixel is black."""
    f = rgb.astype(np.float32)
    s = f.sum(axis=2)
    s[s == 0] = 1.0
    r, g, b = (f[..., i] / s for i in range(3))
    return np.asarray(2 * g - r - b, dtype=np.float32)


def otsu_threshold(values: npt.NDArray[np.float32], bins: int = 256) -> float:
    """Otsu's threshold of a 1-D sample: the cut that maximises the between-class variance."""
    if values.size == 0:
        return 0.0
    lo, hi = float(values.min()), float(values.max())
    if hi - lo < 1e-9:
        return lo
    hist, edges = np.histogram(values, bins=bins, range=(lo, hi))
    p = hist.astype(np.float64) / hist.sum()
    w0 = np.cumsum(p)
    centres = (edges[:-1] + edges[1:]) / 2
    mu0 = np.cumsum(p * centres)
    mu_t = mu0[-1]
    with np.errstate(divide="ignore", invalid="ignore"):
        between = (mu_t * w0 - mu0) ** 2 / (w0 * (1 - w0))
    between[~np.isfinite(between)] = -1
    return float(edges[int(np.argmax(between)) + 1])


def surrounding_ring(
    polygon_mask: npt.NDArray[np.bool_], *, gap_px: int = 2, width_px: int = 6
) -> npt.NDArray[np.bool_]:
    """Pixels between ``gap_px`` and ``gap_px + width_px`` outside the polygon: what the plant stands on."""
    m = polygon_mask.astype(np.uint8)

    def grow(r: int) -> npt.NDArray[np.uint8]:
        return np.asarray(
            cv2.dilate(m, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1,) * 2)), np.uint8
        )

    return (grow(gap_px + width_px) > 0) & ~(grow(gap_px) > 0)


def refine_to_plant(
    rgb: npt.NDArray[np.uint8],
    polygon_mask: npt.NDArray[np.bool_],
    ring_mask: npt.NDArray[np.bool_] | None = None,
) -> tuple[npt.NDArray[np.bool_], Refinement]:
    """The plant's pixels inside ``polygon_mask`` of the RGB crop, and what was done.

    Which Otsu class is the plant: the one whose ExG is farther from the pixels around the
    polygon (``ring_mask``, e.g. :func:`surrounding_ring`): the background inside a polygon looks
    like the ground outside it. That holds for green plants on soil and for a lighter weed on a
    greener turf alike. Without a ring the greener class is the plant.
    """
    inside = polygon_mask.astype(bool)
    n_poly = int(inside.sum())
    if n_poly < 16:
        return inside, Refinement(
            method="polygon",
            polygon_px=n_poly,
            mask_px=n_poly,
            threshold=0.0,
            separation=0.0,
            reason="polygon too small to refine",
        )
    exg = excess_green(rgb)
    vals = exg[inside]
    t = otsu_threshold(vals)
    hi, lo = vals[vals > t], vals[vals <= t]
    sep = float(hi.mean() - lo.mean()) if hi.size and lo.size else 0.0
    plant_is_greener = True
    if ring_mask is not None and ring_mask.any() and hi.size and lo.size:
        ground = float(exg[ring_mask].mean())
        plant_is_greener = abs(float(hi.mean()) - ground) >= abs(float(lo.mean()) - ground)
    side = exg > t if plant_is_greener else exg <= t
    plant = (side & inside).astype(np.uint8)
    k = np.ones((3, 3), np.uint8)
    plant = cv2.morphologyEx(cv2.morphologyEx(plant, cv2.MORPH_OPEN, k), cv2.MORPH_CLOSE, k)
    refined = (plant > 0) & inside
    n_mask = int(refined.sum())
    reason = ""
    if sep < MIN_SEPARATION:
        reason = (
            f"plant and background too alike inside the polygon (ExG separation {sep:.3f} < {MIN_SEPARATION})"
        )
    elif n_mask < MIN_KEPT_FRACTION * n_poly:
        reason = f"kept only {n_mask / n_poly:.0%} of the polygon (< {MIN_KEPT_FRACTION:.0%})"
    if reason:
        return inside, Refinement(
            method="polygon", polygon_px=n_poly, mask_px=n_poly, threshold=t, separation=sep, reason=reason
        )
    return refined, Refinement(
        method="exg-otsu", polygon_px=n_poly, mask_px=n_mask, threshold=t, separation=sep
    )
