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

The simulated camera sees a little past the strip's sides and shows the field reflected there
(``SimCamera``, ``BORDER_REFLECT``), so a plant near a side appears a second time, mirrored
past it, with no entry in the ground truth. Those mirror images (:func:`mirror_plants`) are
leaves on screen: a spray touching one is not a false spray, a target nearer one than any plant
(each within its radius) is neither false nor a position-error sample (``mirror_targets``
counts them), and none is a plant to hit.
Measured on v4's replayed drives of the four test fields: 29 % of the false targets lay past a
side, on the reflection.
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
    fp = np.asarray(footprint_cart_m, np.float64).reshape(-1, 2)
    x0 = cart_x_first_m + float(fp[:, 0].min()) + margin_m
    x1 = cart_x_last_m + float(fp[:, 0].max()) - margin_m
    if field_length_m is not None:
        x0, x1 = max(x0, 0.0), min(x1, field_length_m)
    y0 = max(float(fp[:, 1].min()), bar_y_range_m[0])
    y1 = min(float(fp[:, 1].max()), bar_y_range_m[1])
    return ScoreRegion(x_range_m=(x0, x1), y_range_m=(y0, y1))


@dataclass(frozen=True)
class PlantOutcome:
    plant_id: int
    x_m: float
    y_m: float
    counted: bool
    hit: bool


def mirror_plants(field_map: Field) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """Centres [2N, 2] and radii [2N] of every plant's mirror image about both long sides of the
    strip (y = ±width / 2), as the simulated camera shows the field past them. Every plant is
    mirrored: the camera sees ~2.6 cm past a side, so a plant just inside it shows leaves there
    whether or not its disc crosses the side, and a mirror disc's part inside the strip lies
    within the plant's own disc, so it excuses nothing there. The strip's ends are never in view
    (the drive stops before the footprint reaches them)."""
    c = np.array([p.center_m for p in field_map.plants], np.float64).reshape(-1, 2)
    r = np.array([p.radius_m for p in field_map.plants], np.float64)
    half_w = field_map.width_m / 2
    images = []
    for side in (-half_w, half_w):
        m = c.copy()
        m[:, 1] = 2 * side - m[:, 1]
        images.append(m)
    return np.concatenate(images).reshape(-1, 2), np.concatenate([r, r])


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
    mirror_targets: int = 0
    """Targets on a plant's mirror image past the strip's side (module docstring)."""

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
            "mirror_targets": self.mirror_targets,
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
    mirror_c, mirror_r = mirror_plants(field_map)
    on_screen_c = np.concatenate([centres, mirror_c]).reshape(-1, 2)
    on_screen_r = np.concatenate([radii, mirror_r])
    false_idx = tuple(
        i
        for i, s in enumerate(sprays)
        if not any(
            _touches(s, float(c[0]), float(c[1]), float(r))
            for c, r in zip(on_screen_c, on_screen_r, strict=True)
        )
    )
    first: dict[int, TargetVersion] = {}
    last: dict[int, TargetVersion] = {}
    for v in sorted(targets, key=lambda v: v.t_received_s):
        first.setdefault(v.target_id, v)
        if not v.cancel:
            last[v.target_id] = v
    errors_m: list[float] = []
    false_targets = mirror_targets = 0
    for v in last.values():
        # The nearer of the plants and their mirror images, each within its own radius: a
        # target past a side aims at what the camera showed there, the image.
        d = np.hypot(centres[:, 0] - v.x_field_m, centres[:, 1] - v.y_field_m)
        dm = np.hypot(mirror_c[:, 0] - v.x_field_m, mirror_c[:, 1] - v.y_field_m)
        on_plant = np.flatnonzero(d <= radii)
        on_image = np.flatnonzero(dm <= mirror_r)
        best_plant = float(d[on_plant].min()) if len(on_plant) else np.inf
        best_image = float(dm[on_image].min()) if len(on_image) else np.inf
        if best_image < best_plant:
            mirror_targets += 1
        elif np.isfinite(best_plant):
            errors_m.append(best_plant)
        else:
            false_targets += 1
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
        mirror_targets=mirror_targets,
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
