"""Sprays against the field's ground truth (issue 8, "Scoring against the field's ground truth").

All in field metres (edge.field). Only plants the camera could see count: centres inside the
``ScoreRegion`` (the swath the camera's footprint swept over the driven length, within the
nozzle bar's lateral reach). Then:

- a plant is *hit* when its centre lies inside a spray rectangle (``edge.sim.plan.Spray``; the
  rectangle is where the bar was while the valve was open, so "at the right time" is built in),
  else *missed*;
- a spray whose rectangle touches no plant (the disc of the plant's ``radius_m`` around its
  centre) is a *false spray*: herbicide on bare turf;
- herbicide use = sprayed area / (driven length x bar width), blanket spraying being 100 %;
- position error: each target's latest estimate (field position at its capture time) against
  the nearest plant centre, for targets that lie on a plant (within its ``radius_m``); the
  others are *false targets*;
- capture-to-spray latency: a target's first valve opening minus its capture time;
  capture-to-receipt: its first arrival minus its capture time (the detector and link delay).

The ground truth ends at the strip's long sides (y = ±width / 2). The simulated camera sees a
little past them (2.6 cm a side with the nominal camera on a 0.6 m strip) and shows the field
reflected there (``SimCamera``, ``BORDER_REFLECT``): mirror images of the plants near a side,
and at the seam mirror-symmetric turf that reads as a plant's radiating leaves, which no real
field has. So a target past a side is *off the strip* (``off_strip_targets``): neither false nor
a position-error sample, and a spray whose every target is off the strip is not a false spray.
Measured on replays of v4's drives of the four test fields (30 fps lockstep recordings, 3 phases
× 5 real-time frame patterns, 1 m/s): 37 of 147 false targets lay past a side, on such seams.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from edge.field import Field
from edge.sim.plan import Spray, TargetVersion


@dataclass(frozen=True)
class ScoreRegion:
    """Field x and y ranges (m) whose plants count."""

    x_range_m: tuple[float, float]
    y_range_m: tuple[float, float]

    @property
    def length_m(self) -> float:
        return max(self.x_range_m[1] - self.x_range_m[0], 0.0)

    def contains(self, xy_m: npt.NDArray[np.float64]) -> npt.NDArray[np.bool_]:
        xy = np.asarray(xy_m, np.float64).reshape(-1, 2)
        return (
            (xy[:, 0] >= self.x_range_m[0])
            & (xy[:, 0] <= self.x_range_m[1])
            & (xy[:, 1] >= self.y_range_m[0])
            & (xy[:, 1] <= self.y_range_m[1])
        )


def footprint_extent_m(
    footprint_cart_m: npt.NDArray[np.float64],
) -> tuple[tuple[float, float], tuple[float, float]]:
    """((x min, x max), (y min, y max)) in the cart frame (m) of a camera footprint [N, 2]; a
    corner whose ray misses the ground (NaN) is left out."""
    fp = np.asarray(footprint_cart_m, np.float64).reshape(-1, 2)
    if not np.isfinite(fp).all(axis=1).any():
        raise ValueError("camera footprint: no corner of the image reaches the ground")
    lo, hi = np.nanmin(fp, axis=0), np.nanmax(fp, axis=0)
    return (float(lo[0]), float(hi[0])), (float(lo[1]), float(hi[1]))


def seen_region(
    *,
    cart_x_first_m: float,
    cart_x_last_m: float,
    footprint_cart_m: npt.NDArray[np.float64],
    bar_y_range_m: tuple[float, float],
    field_length_m: float | None = None,
    margin_m: float = 0.0,
) -> ScoreRegion:
    """The swath a camera with ``footprint_cart_m`` [4, 2] swept while the cart drove from
    ``cart_x_first_m`` to ``cart_x_last_m``, cut to the bar's reach (and the strip's length) and
    shrunk along x by ``margin_m`` at both ends (plants only half in the first or last frame)."""
    (fp_x0, fp_x1), (fp_y0, fp_y1) = footprint_extent_m(footprint_cart_m)
    x0 = cart_x_first_m + fp_x0 + margin_m
    x1 = cart_x_last_m + fp_x1 - margin_m
    if field_length_m is not None:
        x0, x1 = max(x0, 0.0), min(x1, field_length_m)
    y0 = max(fp_y0, bar_y_range_m[0])
    y1 = min(fp_y1, bar_y_range_m[1])
    return ScoreRegion(x_range_m=(x0, x1), y_range_m=(y0, y1))


@dataclass(frozen=True)
class PlantOutcome:
    plant_id: int
    x_m: float
    y_m: float
    counted: bool
    hit: bool


def off_strip(y_field_m: float, width_m: float) -> bool:
    """Whether a field point lies past the long sides of a strip ``width_m`` wide, where there is
    no ground truth."""
    return abs(y_field_m) > width_m / 2


def _touches(s: Spray, x_m: float, y_m: float, radius_m: float) -> bool:
    """Whether the spray rectangle overlaps the plant's disc (centre, ``radius_m``)."""
    dx = max(s.x0_m - x_m, 0.0, x_m - s.x1_m)
    dy = max(s.y0_m - y_m, 0.0, y_m - s.y1_m)
    return dx * dx + dy * dy <= radius_m * radius_m


def _pct(values: Sequence[float], q: float, scale: float) -> float | None:
    return None if not values else round(float(np.percentile(np.asarray(values), q)) * scale, 2)


@dataclass(frozen=True)
class SprayScore:
    plants_counted: int
    hit: int
    missed: int
    sprays: int
    false_sprays: int
    sprayed_area_m2: float
    strip_area_m2: float
    targets: int
    false_targets: int
    late_targets: int
    position_error_cm_p50: float | None
    position_error_cm_p95: float | None
    capture_to_spray_ms_p50: float | None
    capture_to_spray_ms_p95: float | None
    capture_to_receipt_ms_p50: float | None
    capture_to_receipt_ms_p95: float | None
    region: ScoreRegion
    plants: tuple[PlantOutcome, ...] = field(repr=False)
    false_spray_indices: tuple[int, ...] = field(repr=False)
    position_errors_m: tuple[float, ...] = field(default=(), repr=False)
    """Each matched target's distance to its plant's centre (the p50 / p95 above), so that
    repeats and fields can be pooled: a p95 over one 24-plant strip is one plant's error."""
    off_strip_targets: int = 0
    """Targets past the strip's sides, where there is no ground truth (module docstring)."""

    @property
    def hit_rate(self) -> float | None:
        return self.hit / self.plants_counted if self.plants_counted else None

    @property
    def herbicide_pct(self) -> float | None:
        """Sprayed area over the strip's area, % (blanket spraying = 100 %)."""
        return 100.0 * self.sprayed_area_m2 / self.strip_area_m2 if self.strip_area_m2 > 0 else None

    def headline(self) -> dict[str, Any]:
        """The table's columns."""
        hr, hp = self.hit_rate, self.herbicide_pct
        return {
            "plants": self.plants_counted,
            "hit": self.hit,
            "missed": self.missed,
            "hit_rate": None if hr is None else round(hr, 3),
            "sprays": self.sprays,
            "false_sprays": self.false_sprays,
            "herbicide_pct": None if hp is None else round(hp, 2),
            "targets": self.targets,
            "false_targets": self.false_targets,
            "late_targets": self.late_targets,
            "off_strip_targets": self.off_strip_targets,
            "pos_err_cm_p50": self.position_error_cm_p50,
            "pos_err_cm_p95": self.position_error_cm_p95,
            "capture_to_spray_ms_p50": self.capture_to_spray_ms_p50,
            "capture_to_spray_ms_p95": self.capture_to_spray_ms_p95,
            "capture_to_receipt_ms_p50": self.capture_to_receipt_ms_p50,
            "capture_to_receipt_ms_p95": self.capture_to_receipt_ms_p95,
        }

    def to_dict(self) -> dict[str, Any]:
        return {
            **self.headline(),
            "sprayed_area_m2": round(self.sprayed_area_m2, 5),
            "strip_area_m2": round(self.strip_area_m2, 5),
            "region": {"x_range_m": list(self.region.x_range_m), "y_range_m": list(self.region.y_range_m)},
            "plants_detail": [p.__dict__ for p in self.plants],
            "false_spray_indices": list(self.false_spray_indices),
            "position_errors_cm": [round(100.0 * e, 3) for e in self.position_errors_m],
        }

    def table(self) -> str:
        """Two aligned lines: the headline's keys and values."""
        h = self.headline()
        cells = [(k, "-" if v is None else str(v)) for k, v in h.items()]
        return "\n".join(
            [
                "  ".join(k.rjust(max(len(k), len(v))) for k, v in cells),
                "  ".join(v.rjust(max(len(k), len(v))) for k, v in cells),
            ]
        )


def score_sprays(
    *,
    field_map: Field,
    sprays: Sequence[Spray],
    targets: Sequence[TargetVersion],
    region: ScoreRegion,
    bar_width_m: float,
    late_target_ids: Sequence[int] = (),
) -> SprayScore:
    """Score one run (module docstring). Pure; every input may be empty."""
    plants = field_map.plants
    centres = np.array([p.center_m for p in plants], np.float64).reshape(-1, 2)
    radii = np.array([p.radius_m for p in plants], np.float64)
    counted = region.contains(centres)
    hit = np.array([any(s.contains(float(x), float(y)) for s in sprays) for x, y in centres], bool)
    first: dict[int, TargetVersion] = {}
    last: dict[int, TargetVersion] = {}
    for v in sorted(targets, key=lambda v: v.t_received_s):
        first.setdefault(v.target_id, v)
        if not v.cancel:
            last[v.target_id] = v
    off_ids = {t for t, v in last.items() if off_strip(v.y_field_m, field_map.width_m)}
    false_idx = tuple(
        i
        for i, s in enumerate(sprays)
        if not any(
            _touches(s, float(c[0]), float(c[1]), float(r)) for c, r in zip(centres, radii, strict=True)
        )
        and not (s.target_ids and all(t in off_ids for t in s.target_ids))
    )
    errors_m: list[float] = []
    false_targets = 0
    for t, v in last.items():
        if t in off_ids:
            continue
        if len(centres):
            dist = np.hypot(centres[:, 0] - v.x_field_m, centres[:, 1] - v.y_field_m)
            k = int(np.argmin(dist))
            if dist[k] <= radii[k]:
                errors_m.append(float(dist[k]))
                continue
        false_targets += 1
    off_strip_targets = len(off_ids)
    opened: dict[int, float] = {}
    for s in sprays:
        for tid in s.target_ids:
            opened[tid] = min(opened.get(tid, np.inf), s.t_open_s)
    to_spray_s = [opened[t] - first[t].t_capture_s for t in opened if t in first]
    to_receipt_s = [v.t_received_s - v.t_capture_s for v in first.values()]
    outcomes = tuple(
        PlantOutcome(
            plant_id=p.plant_id,
            x_m=float(centres[i, 0]),
            y_m=float(centres[i, 1]),
            counted=bool(counted[i]),
            hit=bool(hit[i]),
        )
        for i, p in enumerate(plants)
    )
    n_counted = int(counted.sum())
    n_hit = int((counted & hit).sum())
    return SprayScore(
        plants_counted=n_counted,
        hit=n_hit,
        missed=n_counted - n_hit,
        sprays=len(sprays),
        false_sprays=len(false_idx),
        sprayed_area_m2=float(sum(s.area_m2 for s in sprays)),
        strip_area_m2=region.length_m * bar_width_m,
        targets=len(first),
        false_targets=false_targets,
        late_targets=len(late_target_ids),
        position_error_cm_p50=_pct(errors_m, 50, 100.0),
        position_error_cm_p95=_pct(errors_m, 95, 100.0),
        capture_to_spray_ms_p50=_pct(to_spray_s, 50, 1000.0),
        capture_to_spray_ms_p95=_pct(to_spray_s, 95, 1000.0),
        capture_to_receipt_ms_p50=_pct(to_receipt_s, 50, 1000.0),
        capture_to_receipt_ms_p95=_pct(to_receipt_s, 95, 1000.0),
        region=region,
        plants=outcomes,
        false_spray_indices=false_idx,
        position_errors_m=tuple(errors_m),
        off_strip_targets=off_strip_targets,
    )


def write_score(
    out_dir: Path,
    *,
    score: SprayScore,
    sprays: Sequence[Spray],
    targets: Sequence[TargetVersion],
    field_map: Field,
    extra: dict[str, Any] | None = None,
    name: str = "score",
) -> dict[str, Path]:
    """Write ``NAME.json`` (score, sprays, targets) and ``NAME.png`` (the strip) into ``out_dir``."""
    from edge.sim.picture import draw_strip, write_png

    out_dir.mkdir(parents=True, exist_ok=True)
    doc = {
        "score": score.to_dict(),
        "sprays": [s.to_dict() for s in sprays],
        "targets": [
            {k: (round(v, 5) if isinstance(v, float) else v) for k, v in t.__dict__.items()} for t in targets
        ],
        "field": str(field_map.path),
        **(extra or {}),
    }
    json_path = out_dir / f"{name}.json"
    json_path.write_text(json.dumps(doc, indent=1, default=str))
    png_path = write_png(
        out_dir / f"{name}.png", draw_strip(field_map=field_map, score=score, sprays=sprays, targets=targets)
    )
    return {"json": json_path, "png": png_path}
