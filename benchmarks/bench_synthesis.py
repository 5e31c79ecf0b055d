"""Synthesis and NSPM speed (issue: synthetic-data engine), each against a baseline in the same run.

    .venv/bin/python benchmarks/bench_synthesis.py [--images 24]

1. Background synthesis of one 1200×800 background on one core: image quilting (ours) vs naive
   tiling vs a per-pixel exhaustive search (Efros-Leung) timed on a small crop and extrapolated
   per pixel (the paper's O(u·v·s²) with s = 24).
2. ``nutsedge synth images`` throughput, 1200×800, every core, including the background pool.
3. NSPM P_S of a 1200×800 image with 10 plants: box-restricted and vectorised (ours) vs the
   same sum evaluated over the whole frame for every plant.
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _report import report

from train.materials.library import save_library
from train.materials.procedural import procedural_materials
from train.synth.dataset import SynthConfig, synth_dataset
from train.synth.nspm import nspm_image, point_segment_distance_px
from train.synth.texture import efros_leung_exhaustive, synthesize_texture, tile_texture


def best_of(fn, repeat: int = 3) -> float:  # type: ignore[no-untyped-def]
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def nspm_full_frame(skeletons: list[np.ndarray], shape_hw: tuple[int, int], sigma: float) -> np.ndarray:
    """Baseline: eq. (3) evaluated at every pixel of the frame for every plant (no box)."""
    h, w = shape_hw
    vs, us = np.mgrid[0:h, 0:w]
    pts = np.stack([us.ravel() + 0.5, vs.ravel() + 0.5], 1)
    out = np.zeros(h * w, np.float32)
    for seg in skeletons:
        d = point_segment_distance_px(pts, seg)
        out = np.maximum(out, np.clip(np.exp(-(d**2) / (2 * sigma**2)).sum(1), 0, 1))
    return out.reshape(h, w)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--images", type=int, default=64)
    args = ap.parse_args()
    cv2.setNumThreads(1)
    templates, bgs = procedural_materials(n_templates=24, n_backgrounds=8, seed=0)
    rows = []

    t_quilt = best_of(lambda: synthesize_texture(bgs, (800, 1200), np.random.default_rng(0)))
    t_tile = best_of(lambda: tile_texture(bgs, (800, 1200), np.random.default_rng(0)))
    crop = (12, 12)
    t_el = best_of(lambda: efros_leung_exhaustive(bgs[0][:96, :96], crop, np.random.default_rng(0)), repeat=1)
    t_el_full = t_el / (crop[0] * crop[1]) * 1200 * 800
    rows.append(
        {
            "task": "background 1200x800, 1 core",
            "method": "image quilting (ours), s=24",
            "seconds": t_quilt,
            "vs ours": 1.0,
        }
    )
    rows.append(
        {
            "task": "background 1200x800, 1 core",
            "method": "naive tiling",
            "seconds": t_tile,
            "vs ours": t_tile / t_quilt,
        }
    )
    rows.append(
        {
            "task": "background 1200x800, 1 core",
            "method": f"exhaustive per-pixel, s=24, 96px source (timed on {crop[0]}x{crop[1]}, extrapolated)",
            "seconds": t_el_full,
            "vs ours": t_el_full / t_quilt,
        }
    )

    with tempfile.TemporaryDirectory() as tmp:
        lib = Path(tmp) / "lib"
        save_library(lib, templates, bgs)
        pool = 4
        t0 = time.perf_counter()
        synth_dataset(
            lib, Path(tmp) / "ds", SynthConfig(n_images=0, seed=0, background_pool=pool), progress=False
        )
        t_pool = time.perf_counter() - t0
        cfg = SynthConfig(n_images=args.images, seed=0, background_pool=pool)
        t0 = time.perf_counter()
        summary = synth_dataset(lib, Path(tmp) / "ds", cfg, progress=False)
        t_img = time.perf_counter() - t0
    n = summary["images"]
    rows.append(
        {
            "task": f"synth {pool} pool backgrounds 1500x1000, {cfg.n_workers} workers",
            "method": "texture synthesis, once per dataset",
            "seconds": t_pool,
        }
    )
    rows.append(
        {
            "task": f"synth images 1200x800, {cfg.n_workers} workers",
            "method": f"{n} images, pool reused (worker start-up included)",
            "seconds": t_img,
            "images_per_s": n / t_img,
        }
    )
    rows.append(
        {
            "task": "synth images 1200x800, whole run",
            "method": f"{n} images + pool",
            "seconds": t_img + t_pool,
            "images_per_s": n / (t_img + t_pool),
        }
    )

    rng = np.random.default_rng(0)
    skels, boxes = [], []
    for t in templates[:10]:
        theta = rng.uniform(0, 2 * math.pi)
        c, s = math.cos(theta), math.sin(theta)
        off = np.array([rng.uniform(150, 1050), rng.uniform(150, 650)])
        rot = np.array([[c, s], [-s, c]])
        seg = t.skeleton_px.reshape(-1, 2, 2) - np.array(t.center_px)
        seg = (seg @ rot.T + off).reshape(-1, 4)
        skels.append(seg.astype(np.float32))
        pts = seg.reshape(-1, 2)
        boxes.append([*(pts.min(0) - 15), *(pts.max(0) + 15)])
    b = np.clip(np.array(boxes), 0, [1200, 800, 1200, 800])
    t_ours = best_of(lambda: nspm_image(skels, b, (800, 1200), 12.0), repeat=5)
    t_full = best_of(lambda: nspm_full_frame(skels, (800, 1200), 12.0), repeat=1)
    rows.append(
        {
            "task": "NSPM 1200x800, 10 plants",
            "method": "box-restricted, vectorised (ours)",
            "seconds": t_ours,
            "vs ours": 1.0,
        }
    )
    rows.append(
        {
            "task": "NSPM 1200x800, 10 plants",
            "method": "whole frame per plant",
            "seconds": t_full,
            "vs ours": t_full / t_ours,
        }
    )
    report("synthesis", rows, {"targets": {"background_s": 2.0, "images_per_s": 2.0, "nspm_ms": 50}})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
