"""``nutsedge synth field``: a long strip of synthetic turf with nutsedge at known positions.

The simulator's ground truth (DESIGN.md "Field"; format and frame in :mod:`edge.field`).
The turf is quilted from the library's background patches (III-A.3) over the whole strip, a
slow brightness profile along it stands for clouds and shade (``lighting``), and plants are
pasted with the recombination of III-A.4 at positions drawn uniformly over the strip
(a Poisson number, ``density_per_m2`` on average). Templates are assumed to be at the field's
ground resolution (procedural ones are 2 px/mm = 2000 px/m, the paper's camera at 0.5 m).

``appearance`` (train.synth.appearance; ``nutsedge synth field --appearance hard``) recolours,
scales and overgrows each plant as synthesis does, casts soft shadows over the strip and gives
the whole field one white balance. Blur, noise and exposure belong to the simulated camera
(edge.capture.SimCamera), not to the ground.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from edge.field import FORMAT, VERSION
from train.materials.library import Template, load_library, write_image
from train.materials.procedural import procedural_materials
from train.synth.appearance import (
    AppearanceParams,
    cast_shadows,
    draw,
    draw_blades,
    recolour_template,
    turf_hsv,
)
from train.synth.recombine import paper_matrix, paste_template, transform_points
from train.synth.texture import synthesize_texture

MAX_JPEG_SIDE_PX = 65500
"""The longest side a JPEG (so a field image) can have."""


@dataclass(frozen=True)
class FieldConfig:
    length_m: float = 20.0
    width_m: float = 0.7
    """Across the strip. 0.7 m is the nozzle bar's reach and wider than the nominal camera's view
    (0.653 m at 0.5 m): a narrower strip shows the camera its reflection past the sides, where
    the ground truth ends (edge/sim/score.py leaves that unscored). The fields made before
    2026-12-21 are 0.6 m; their scripts pin it."""
    px_per_m: float = 2000.0
    density_per_m2: float = 4.0
    lighting: float = 0.15
    """Amplitude of the brightness profile along the strip (0 = even light)."""
    seed: int = 0
    jpeg_quality: int = 88
    appearance: AppearanceParams | None = None
    appearance_name: str = "paper"
    """What ``appearance`` was made from (a preset name or a file), for the field's record."""

    def __post_init__(self) -> None:
        for key in ("length_m", "width_m", "px_per_m"):
            if not getattr(self, key) > 0:
                raise ValueError(f"{key} must be > 0, got {getattr(self, key)}")
        long_side_px = round(max(self.length_m, self.width_m) * self.px_per_m)
        if long_side_px > MAX_JPEG_SIDE_PX:
            raise ValueError(
                f"a {self.length_m:g} m strip at {self.px_per_m:g} px/m is {long_side_px} px long; a field "
                f"image (JPEG) holds at most {MAX_JPEG_SIDE_PX} px, so at most "
                f"{MAX_JPEG_SIDE_PX / self.px_per_m:.1f} m at this resolution: make several fields "
                "(other seeds) or lower px_per_m"
            )
        if self.density_per_m2 < 0 or not 0 <= self.lighting < 1:
            raise ValueError(
                f"density_per_m2 must be >= 0 and lighting in [0, 1), got {self.density_per_m2}, {self.lighting}"
            )


def _to_field_m(uv_px: np.ndarray, cfg: FieldConfig) -> np.ndarray:
    uv = np.asarray(uv_px, np.float64).reshape(-1, 2)
    return np.stack([uv[:, 1] / cfg.px_per_m, uv[:, 0] / cfg.px_per_m - cfg.width_m / 2], axis=1)


def synth_field(
    out_dir: str | Path,
    cfg: FieldConfig,
    *,
    library_dir: str | Path | None = None,
) -> Path:
    """Write ``out_dir/field.jpg`` and ``out_dir/field.json``; returns the JSON's path."""
    rng = np.random.default_rng(np.random.SeedSequence(cfg.seed, spawn_key=(7,)))
    if library_dir is not None:
        lib = load_library(library_dir)
        templates: list[Template] = list(lib.templates)
        backgrounds = list(lib.backgrounds)
    else:
        templates, backgrounds = procedural_materials(n_templates=40, n_backgrounds=10, seed=cfg.seed)
    if not backgrounds:
        raise ValueError("the library has no background patches to make turf from")
    rows, cols = round(cfg.length_m * cfg.px_per_m), round(cfg.width_m * cfg.px_per_m)
    canvas = synthesize_texture(backgrounds, (rows, cols), rng)
    if cfg.lighting > 0:
        n_knots = max(int(cfg.length_m / 1.5), 2) + 2
        knots = rng.normal(0.0, cfg.lighting, n_knots).astype(np.float32)
        profile = cv2.resize(knots[:, None], (1, rows), interpolation=cv2.INTER_CUBIC)[:, 0]
        canvas = np.clip(canvas.astype(np.float32) * (1.0 + profile)[:, None, None], 0, 255).astype(np.uint8)
    n = int(rng.poisson(cfg.density_per_m2 * cfg.length_m * cfg.width_m)) if templates else 0
    look = cfg.appearance
    turf = turf_hsv(canvas) if look is not None else (0.0, 0.0, 0.0)
    plants: list[dict[str, Any]] = []
    for k in range(n):
        t = templates[int(rng.integers(len(templates)))]
        theta = float(rng.uniform(0, 2 * math.pi))
        centre_px = (float(rng.uniform(0, cols)), float(rng.uniform(0, rows)))
        scale = draw(rng, look.scale) if look is not None else 1.0
        if look is not None:
            t, _ = recolour_template(t, rng, look, turf)
        m = paper_matrix(theta, centre_px, t.center_px, scale)
        light = float(1.0 + rng.uniform(-0.1, 0.1))
        tint = Template(
            template_id=t.template_id,
            rgba=np.dstack([np.clip(t.rgba[:, :, :3] * light, 0, 255).astype(np.uint8), t.rgba[:, :, 3]]),
            polygon_px=t.polygon_px,
            skeleton_px=t.skeleton_px,
            center_px=t.center_px,
            skeleton_source=t.skeleton_source,
            source=t.source,
        )
        placed = paste_template(canvas, tint, m)
        if placed is None:
            continue
        if look is not None:
            (x0, y0, x1, y1), alpha = placed
            mask = np.zeros(canvas.shape[:2], bool)
            mask[y0:y1, x0:x1] = alpha > 0.5
            draw_blades(canvas, mask, (x0, y0, x1, y1), int(round(draw(rng, look.blades_per_plant))), rng)
        seg = t.skeleton_px.reshape(-1, 4)
        seg_px = np.concatenate([transform_points(seg[:, :2], m), transform_points(seg[:, 2:], m)], axis=1)
        seg_m = np.concatenate([_to_field_m(seg_px[:, :2], cfg), _to_field_m(seg_px[:, 2:], cfg)], axis=1)
        poly_m = _to_field_m(transform_points(t.polygon_px, m), cfg)
        c_m = _to_field_m(np.array([centre_px]), cfg)[0]
        plants.append(
            {
                "id": k,
                "center_m": [round(float(c_m[0]), 5), round(float(c_m[1]), 5)],
                "radius_m": round(float(np.linalg.norm(poly_m - c_m, axis=1).max()), 5),
                "skeleton_m": np.round(seg_m, 5).tolist(),
                "polygon_m": np.round(poly_m, 5).tolist(),
                "template_id": t.template_id,
            }
        )
    if look is not None:
        canvas = _shadows_and_white_balance(canvas, rng, look)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    write_image(out / "field.jpg", canvas, jpeg_quality=cfg.jpeg_quality)
    doc = {
        "format": FORMAT,
        "version": VERSION,
        "image": "field.jpg",
        "px_per_m": cfg.px_per_m,
        "length_m": cfg.length_m,
        "width_m": cfg.width_m,
        "seed": cfg.seed,
        "density_per_m2": cfg.density_per_m2,
        "lighting": cfg.lighting,
        "library": str(library_dir) if library_dir is not None else "procedural",
        "appearance": cfg.appearance_name,
        "plants": plants,
    }
    tmp = out / ".field.json.tmp"
    tmp.write_text(json.dumps(doc, indent=1))
    os.replace(tmp, out / "field.json")
    return out / "field.json"


def _shadows_and_white_balance(
    canvas: np.ndarray, rng: np.random.Generator, look: AppearanceParams
) -> np.ndarray:
    """Cast shadows over the strip (one soft mask for all of it, covering the drawn cover times
    the shadow share: as much shade as synthesis puts in its images), then one white balance."""
    if look.cast_shadow_share > 0:
        cover = draw(rng, look.cast_shadow_cover) * look.cast_shadow_share
        canvas = cast_shadows(canvas, rng, draw(rng, look.cast_shadow_darkening), cover)
    wb = np.array([draw(rng, look.white_balance), 1.0, draw(rng, look.white_balance)], np.float32)
    return np.clip(canvas.astype(np.float32) * wb + 0.5, 0, 255).astype(np.uint8)
