"""Skeleton decoder benchmark (paper III-B.4): time per instance and per 10-plant 1200×800 frame
on one core, against a classic baseline in the same run, and the plant-centre error on synthetic
plants (clean NSPM, model-like maps, and model-like maps with per-pixel noise).

Baseline: threshold at 0.3 + Lantuejoul's morphological skeleton (union over k of
E^k(X) minus its opening, iterated cv2.erode / cv2.morphologyEx) with the probability-weighted
centroid as the centre: what one writes without the NMS decoder.

Run: .venv/bin/python benchmarks/bench_decoder.py  -> table on stdout, benchmarks/results/decoder.json
"""

from __future__ import annotations

import json
import math
import platform
import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt

from edge.skeleton import DecoderParams, decode_frame, decode_instance
from train.metrics.skeleton_similarity import skeleton_similarity
from train.metrics.synthetic_plants import SyntheticPlant, degrade_map, plant_map, random_plant

N_PLANTS = 200
N_FRAMES = 20
FRAME_HW = (800, 1200)
OUT = Path(__file__).resolve().parent / "results" / "decoder.json"


def lantuejoul(
    prob: npt.NDArray[np.float32], threshold: float = 0.3
) -> tuple[npt.NDArray[np.bool_], tuple[float, float] | None]:
    """Baseline: morphological skeleton of {p > threshold} and the weighted centroid (map px)."""
    x = (prob > threshold).astype(np.uint8)
    kernel = cv2.getStructuringElement(cv2.MORPH_CROSS, (3, 3))
    skel = np.zeros_like(x)
    while x.any():
        opened = np.asarray(cv2.morphologyEx(x, cv2.MORPH_OPEN, kernel), dtype=np.uint8)
        skel |= x & (1 - opened)
        x = np.asarray(cv2.erode(x, kernel), dtype=np.uint8)
    w = np.where(prob > threshold, prob, 0).astype(np.float64)
    if w.sum() <= 0:
        return skel.astype(bool), None
    rows, cols = np.indices(prob.shape)
    return skel.astype(bool), (
        float((w * (cols + 0.5)).sum() / w.sum()),
        float((w * (rows + 0.5)).sum() / w.sum()),
    )


def _timed(fn: Any, *args: Any, **kw: Any) -> tuple[Any, float]:
    t0 = time.perf_counter()
    out = fn(*args, **kw)
    return out, time.perf_counter() - t0


def _pct(x: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(x, dtype=np.float64), q)) if x else math.nan


def instances(variant: str, seed: int) -> list[dict[str, Any]]:
    rng = np.random.default_rng(seed)
    rows = []
    for _ in range(N_PLANTS):
        plant = random_plant(rng, centre_px=(300.0 + rng.uniform(0, 1), 300.0 + rng.uniform(0, 1)))
        m = plant_map(plant)
        if variant == "model_like":
            m = degrade_map(m, rng)
        elif variant == "model_like_pixel_noise":
            m = degrade_map(m, rng, pixel_noise_std=0.05)
        off = plant.box_xyxy_px[:2]
        d, t_dec = _timed(decode_instance, m, offset_uv_px=off)
        (bskel, bc), t_base = _timed(lantuejoul, m)
        err = (
            math.inf
            if d.centre_px is None
            else math.hypot(d.centre_px[0] - plant.centre_px[0], d.centre_px[1] - plant.centre_px[1])
        )
        berr = (
            math.inf
            if bc is None
            else math.hypot(bc[0] + off[0] - plant.centre_px[0], bc[1] + off[1] - plant.centre_px[1])
        )
        rows.append(
            {
                "ms": t_dec * 1e3,
                "ms_baseline": t_base * 1e3,
                "box_px": m.shape[0] * m.shape[1],
                "centre_err_px": err,
                "centre_err_baseline_px": berr,
                "method": d.centre_method,
                "leaves_true": len(plant.segments_px),
                "leaves_found": d.n_leaves,
                "c_s": skeleton_similarity(d.skeleton_uv_px, plant.segments_px),
                "c_s_reverse": skeleton_similarity(plant.segments_px, d.skeleton_uv_px),
                "c_s_baseline": skeleton_similarity(bskel, plant.segments_px, s_o_offset_uv_px=off),
            }
        )
    return rows


def frame(rng: np.random.Generator) -> list[SyntheticPlant]:
    """10 plants on a 1200×800 frame, centres on a jittered 5×2 grid, boxes clipped to the frame."""
    plants = []
    for k in range(10):
        cu = 120 + 240 * (k % 5) + rng.uniform(-40, 40)
        cv = 200 + 400 * (k // 5) + rng.uniform(-60, 60)
        plants.append(random_plant(rng, centre_px=(cu, cv), frame_hw=FRAME_HW))
    return plants


def main() -> int:
    cv2.setNumThreads(1)
    result: dict[str, Any] = {
        "machine": f"{platform.processor() or platform.machine()}, cv2.setNumThreads(1)",
        "opencv": cv2.__version__,
        "params": DecoderParams().__dict__,
        "plants": "3-8 leaves >= 25° apart, 40-150 px, NSPM σ 12 px over the box padded 6 px",
    }
    decode_instance(np.zeros((10, 10), np.float32))  # warm-up
    print(
        f"{'variant':<24}{'ms p50':>8}{'ms p95':>8}{'base p50':>9}{'ctr p50':>8}{'ctr p95':>8}"
        f"{'base ctr':>9}{'C_s':>6}{'C_s rev':>8}{'leaves ok':>10}"
    )
    for seed, variant in enumerate(("clean", "model_like", "model_like_pixel_noise")):
        rows = instances(variant, seed)
        errs = [r["centre_err_px"] for r in rows]
        summary = {
            "n": len(rows),
            "ms_p50": _pct([r["ms"] for r in rows], 50),
            "ms_p95": _pct([r["ms"] for r in rows], 95),
            "ms_max": max(r["ms"] for r in rows),
            "ms_baseline_p50": _pct([r["ms_baseline"] for r in rows], 50),
            "box_px_p50": _pct([r["box_px"] for r in rows], 50),
            "centre_err_px_p50": _pct(errs, 50),
            "centre_err_px_p95": _pct(errs, 95),
            "centre_err_px_max": max(errs),
            "centre_err_baseline_px_p50": _pct([r["centre_err_baseline_px"] for r in rows], 50),
            "centre_err_baseline_px_p95": _pct([r["centre_err_baseline_px"] for r in rows], 95),
            "centre_method_segments": sum(r["method"] == "segments" for r in rows) / len(rows),
            "leaves_exact": sum(r["leaves_true"] == r["leaves_found"] for r in rows) / len(rows),
            "c_s_p50": _pct([r["c_s"] for r in rows], 50),
            "c_s_reverse_p50": _pct([r["c_s_reverse"] for r in rows if math.isfinite(r["c_s_reverse"])], 50),
            "c_s_baseline_p50": _pct([r["c_s_baseline"] for r in rows], 50),
        }
        result[variant] = summary
        s = summary
        print(
            f"{variant:<24}{s['ms_p50']:>8.2f}{s['ms_p95']:>8.2f}{s['ms_baseline_p50']:>9.2f}"
            f"{s['centre_err_px_p50']:>8.2f}{s['centre_err_px_p95']:>8.2f}{s['centre_err_baseline_px_p50']:>9.2f}"
            f"{s['c_s_p50']:>6.2f}{s['c_s_reverse_p50']:>8.2f}{s['leaves_exact']:>10.2f}"
        )
    rng = np.random.default_rng(100)
    t_frames, t_base_frames = [], []
    for _ in range(N_FRAMES):
        plants = frame(rng)
        maps = [degrade_map(plant_map(p), rng) for p in plants]
        offs = [p.box_xyxy_px[:2] for p in plants]
        _, t = _timed(decode_frame, maps, offs)
        t_frames.append(t * 1e3)
        t0 = time.perf_counter()
        for m in maps:
            lantuejoul(m)
        t_base_frames.append((time.perf_counter() - t0) * 1e3)
    result["frame_10_plants_1200x800"] = {
        "n_frames": N_FRAMES,
        "ms_p50": _pct(t_frames, 50),
        "ms_p95": _pct(t_frames, 95),
        "ms_max": max(t_frames),
        "ms_baseline_p50": _pct(t_base_frames, 50),
        "ratio_to_baseline_p50": _pct(t_frames, 50) / _pct(t_base_frames, 50),
    }
    f = result["frame_10_plants_1200x800"]
    print(
        f"frame (10 plants, 1200x800, model-like maps at box resolution): p50 {f['ms_p50']:.1f} ms, "
        f"p95 {f['ms_p95']:.1f} ms, max {f['ms_max']:.1f} ms; baseline p50 {f['ms_baseline_p50']:.1f} ms "
        f"(ratio {f['ratio_to_baseline_p50']:.2f})"
    )
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps(result, indent=1, default=float))
    print(f"wrote {OUT}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
