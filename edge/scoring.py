"""Targets against a simulated field's ground truth: found, missed and duplicated plants.

A target the daemon sent (journal ``sent`` line, flag NEW) was at cart-frame (x, y) when its frame
was captured; with the simulated cart's position at that frame it lies at field
(cart_x + x, y). It *hits* the nearest plant whose centre is within ``match_radius_m``; a plant
hit by several target ids is *duplicated* (one plant, one target broken); a target near no
plant is *false*; a plant the camera passed over with no target is *missed*.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from edge.field import Field


@dataclass(frozen=True)
class TargetScore:
    plants_seen: int
    """Plants whose centre passed through the camera's footprint."""
    hit: int
    missed: int
    duplicated: int
    false_targets: int
    targets: int
    position_error_m_p50: float | None
    position_error_m_p95: float | None

    @property
    def hit_rate(self) -> float | None:
        return self.hit / self.plants_seen if self.plants_seen else None

    def to_dict(self) -> dict[str, Any]:
        return {**self.__dict__, "hit_rate": self.hit_rate}


def score_targets(
    sent: Sequence[dict[str, Any]],
    field: Field,
    *,
    cart_x_of_frame: Callable[[int], float],
    seen_x_range_m: tuple[float, float],
    footprint_y_m: tuple[float, float],
    match_radius_m: float = 0.03,
) -> TargetScore:
    """Score the journal's first sending of each target id (``sent`` entries) against ``field``.

    seen_x_range_m: field x the camera's footprint swept during the run; footprint_y_m: its
    lateral extent (cart y). Plants outside them could not be seen and are not counted.
    """
    first: dict[int, dict[str, Any]] = {}
    for e in sent:
        first.setdefault(int(e["target_id"]), e)
    centres = np.array([p.center_m for p in field.plants], np.float64).reshape(-1, 2)
    lo, hi = seen_x_range_m
    seen = (
        (centres[:, 0] >= lo)
        & (centres[:, 0] <= hi)
        & (centres[:, 1] >= footprint_y_m[0])
        & (centres[:, 1] <= footprint_y_m[1])
    )
    hits: dict[int, list[int]] = {}
    errors: list[float] = []
    false_targets = 0
    for tid, e in first.items():
        xy = np.array([cart_x_of_frame(int(e["frame_index"])) + float(e["x_cart_m"]), float(e["y_cart_m"])])
        if len(centres) == 0:
            false_targets += 1
            continue
        d = np.linalg.norm(centres - xy, axis=1)
        k = int(np.argmin(d))
        if d[k] <= match_radius_m:
            hits.setdefault(k, []).append(tid)
            errors.append(float(d[k]))
        else:
            false_targets += 1
    hit = sum(1 for k in hits if seen[k])
    err = np.array(errors) if errors else None
    return TargetScore(
        plants_seen=int(seen.sum()),
        hit=hit,
        missed=int(seen.sum()) - hit,
        duplicated=sum(1 for ids in hits.values() if len(ids) > 1),
        false_targets=false_targets,
        targets=len(first),
        position_error_m_p50=None if err is None else float(np.percentile(err, 50)),
        position_error_m_p95=None if err is None else float(np.percentile(err, 95)),
    )
