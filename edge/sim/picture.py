"""The strip drawn top-down: plants, sprays and misses, as a PNG.

The field image is downscaled to ``px_per_m`` and laid out with the driving direction (+x) to
the right and the cart's right (+y) down, cut into rows of ``row_length_m`` stacked top to
bottom. Drawn on it: spray rectangles (translucent blue), false sprays (orange outline), plant
centres (green: hit, red: missed, grey ring: not counted), the targets' field positions (yellow
crosses) and everything outside the scored region dimmed.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np
import numpy.typing as npt

from edge.field import Field
from edge.sim.plan import Spray, TargetVersion
from edge.sim.score import SprayScore

RGB = tuple[int, int, int]
BLUE: RGB = (40, 90, 255)
ORANGE: RGB = (255, 150, 0)
GREEN: RGB = (40, 230, 60)
RED: RGB = (255, 40, 40)
GREY: RGB = (200, 200, 200)
YELLOW: RGB = (255, 255, 0)


def _strip_image(field_map: Field, px_per_m: float) -> npt.NDArray[np.uint8]:
    """The field image as [y rows, x cols] RGB at ``px_per_m`` (a plain background if unreadable)."""
    w = max(int(round(field_map.length_m * px_per_m)), 1)
    h = max(int(round(field_map.width_m * px_per_m)), 1)
    img = cv2.imread(str(field_map.image_path), cv2.IMREAD_REDUCED_COLOR_4)
    if img is None:
        return np.full((h, w, 3), (60, 90, 50), np.uint8)
    rgb = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)  # rows = x, cols = y
    return np.ascontiguousarray(cv2.resize(rgb.transpose(1, 0, 2), (w, h), interpolation=cv2.INTER_AREA))


def draw_strip(
    *,
    field_map: Field,
    score: SprayScore,
    sprays: Sequence[Spray],
    targets: Sequence[TargetVersion] = (),
    px_per_m: float = 250.0,
    row_length_m: float = 2.0,
) -> npt.NDArray[np.uint8]:
    """RGB uint8 picture of the strip (module docstring)."""
    canvas = _strip_image(field_map, px_per_m)
    h, w = canvas.shape[:2]
    half = field_map.width_m / 2

    def uv(x_m: float, y_m: float) -> tuple[int, int]:
        return int(round(x_m * px_per_m)), int(round((y_m + half) * px_per_m))

    x0, x1 = score.region.x_range_m
    y0, y1 = score.region.y_range_m
    keep = np.zeros((h, w), bool)
    (u0, v0), (u1, v1) = uv(x0, y0), uv(x1, y1)
    keep[max(v0, 0) : max(v1, 0), max(u0, 0) : max(u1, 0)] = True
    canvas[~keep] = (canvas[~keep] * 0.45).astype(np.uint8)
    overlay = canvas.copy()
    for s in sprays:
        cv2.rectangle(overlay, uv(s.x0_m, s.y0_m), uv(s.x1_m, s.y1_m), BLUE, thickness=-1)
    canvas = np.asarray(cv2.addWeighted(overlay, 0.45, canvas, 0.55, 0.0), np.uint8)
    false = set(score.false_spray_indices)
    for i, s in enumerate(sprays):
        if i in false:
            cv2.rectangle(canvas, uv(s.x0_m, s.y0_m), uv(s.x1_m, s.y1_m), ORANGE, thickness=2)
    latest: dict[int, TargetVersion] = {}
    for t in sorted(targets, key=lambda t: t.t_received_s):
        if not t.cancel:
            latest[t.target_id] = t
    for t in latest.values():
        cv2.drawMarker(canvas, uv(t.x_field_m, t.y_field_m), YELLOW, cv2.MARKER_CROSS, 9, 1)
    for p in score.plants:
        c = uv(p.x_m, p.y_m)
        if not p.counted:
            cv2.circle(canvas, c, 5, GREY, 1, cv2.LINE_AA)
        else:
            cv2.circle(canvas, c, 5, GREEN if p.hit else RED, -1, cv2.LINE_AA)
    row_px = max(int(round(row_length_m * px_per_m)), 1)
    n_rows = max(math.ceil(w / row_px), 1)
    gap, label_h = 6, 16
    out = np.full((n_rows * (h + label_h + gap) + 24, row_px, 3), 255, np.uint8)
    for r in range(n_rows):
        seg = canvas[:, r * row_px : (r + 1) * row_px]
        top = r * (h + label_h + gap) + label_h
        out[top : top + h, : seg.shape[1]] = seg
        cv2.putText(
            out,
            f"x {r * row_length_m:.1f}-{(r + 1) * row_length_m:.1f} m",
            (2, top - 4),
            cv2.FONT_HERSHEY_SIMPLEX,
            0.4,
            (0, 0, 0),
            1,
            cv2.LINE_AA,
        )
    hr = score.hit_rate
    hp = score.herbicide_pct
    legend = (
        f"hit {score.hit}/{score.plants_counted}"
        + (f" ({100 * hr:.0f}%)" if hr is not None else "")
        + f"  false sprays {score.false_sprays}"
        + (f"  herbicide {hp:.1f}%" if hp is not None else "")
        + "  green hit, red missed, blue spray, orange false"
    )
    cv2.putText(out, legend, (2, out.shape[0] - 8), cv2.FONT_HERSHEY_SIMPLEX, 0.35, (0, 0, 0), 1, cv2.LINE_AA)
    return out


def write_png(path: Path, rgb: npt.NDArray[np.uint8]) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)):
        raise OSError(f"{path}: could not write the PNG (is the folder writable?)")
    return path
