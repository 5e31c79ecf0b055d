"""Skeleton decoder benchmark (paper III-B.4): time and accuracy at box resolution and capped.

For each set of synthetic plants with known skeletons it decodes every map twice, at box
resolution (``max_map_side_px=None``) and capped (the default ``DecoderParams()``), and once with
a classic baseline, and reports per instance: time p50/p95 (one thread, cv2.setNumThreads(1)),
plant-centre error p50/p95 (frame px) and C_s both ways (eq. (10), d = 5 px). Then the time per
10-plant 1200×800 frame (decode_frame) for both. Budget of the issue: <= 10 ms an instance and
<= 30 ms a 10-plant frame on one core.

Sets: "clean" (the NSPM, eq. (3)), "model_like" (degrade_map: 28×28 RoI, peak 0.7, blotches,
noise, pasted back bilinearly), "model_like_pixel_noise" (plus per-pixel noise), and
"roi28_box200_300" (boxes 200-300 px a side: a degraded 28×28 RoI map pasted over the box with
edge.skeleton.box_map_from_roi, as the edge does). Frames: "frame10" (plants of the sets above)
and "frame10_roi28_box200_300" (10 plants with 200-300 px boxes).

Baseline: threshold at 0.3 + Lantuejoul's morphological skeleton (union over k of E^k(X) minus
its opening) with the probability-weighted centroid as the centre.

Run: .venv/bin/python benchmarks/bench_decoder.py [--plants 200] [--frames 20] [--sweep 64,80,96]
-> table on stdout, benchmarks/results/decoder.json. --sweep adds capped rows for other caps.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt

from edge.skeleton import DecodedPlant, DecoderParams, box_map_from_roi, decode_frame, decode_instance
from train.metrics.skeleton_similarity import skeleton_similarity

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))  # the synthetic plants of the tests
from helpers.synthetic_plants import SyntheticPlant, degrade_map, plant_map, random_plant

FRAME_HW = (800, 1200)
ROI_PX = 28
OUT = Path(__file__).resolve().parent / "results" / "decoder.json"

Map = npt.NDArray[np.float32]
Case = tuple[SyntheticPlant, Map, tuple[int, int]]  # plant, map at box resolution, its offset (u, v)
Decoder = Callable[[Map, tuple[int, int]], DecodedPlant]


def lantuejoul(prob: Map, threshold: float = 0.3) -> tuple[npt.NDArray[np.bool_], tuple[float, float] | None]:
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


def _pct(x: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(x, dtype=np.float64), q)) if x else math.nan


def roi_case(plant: SyntheticPlant, rng: np.random.Generator) -> Case:
    """The plant's map as the edge sees it: a model-like 28×28 RoI map over its box, pasted back
    at box resolution with box_map_from_roi (bilinear), clipped to the frame."""
    full = plant_map(plant)
    x0, y0, x1, y1 = plant.box_xyxy_px
    roi = np.asarray(
        cv2.resize(degrade_map(full, rng), (ROI_PX, ROI_PX), interpolation=cv2.INTER_AREA), np.float32
    )
    m, off = box_map_from_roi(roi, (float(x0), float(y0), float(x1), float(y1)), FRAME_HW)
    return plant, m, off


def big_plant(rng: np.random.Generator, centre_px: tuple[float, float]) -> SyntheticPlant:
    """A plant whose box is 200-300 px on its longer side (rejection sampling)."""
    while True:
        p = random_plant(rng, centre_px=centre_px, length_px=(80.0, 150.0), frame_hw=FRAME_HW)
        x0, y0, x1, y1 = p.box_xyxy_px
        if 200 <= max(x1 - x0, y1 - y0) <= 300:
            return p


def instance_cases(variant: str, n: int, seed: int) -> list[Case]:
    rng = np.random.default_rng(seed)
    cases = []
    for _ in range(n):
        centre = (300.0 + rng.uniform(0, 1), 300.0 + rng.uniform(0, 1))
        if variant == "roi28_box200_300":
            cases.append(
                roi_case(big_plant(rng, (600.0 + rng.uniform(0, 1), 400.0 + rng.uniform(0, 1))), rng)
            )
            continue
        plant = random_plant(rng, centre_px=centre)
        m = plant_map(plant)
        if variant == "model_like":
            m = degrade_map(m, rng)
        elif variant == "model_like_pixel_noise":
            m = degrade_map(m, rng, pixel_noise_std=0.05)
        cases.append((plant, m, (plant.box_xyxy_px[0], plant.box_xyxy_px[1])))
    return cases


def frame_cases(variant: str, n_frames: int, seed: int) -> list[list[Case]]:
    """Frames of 10 plants on 1200×800, centres on a jittered 5×2 grid, boxes clipped to it."""
    rng = np.random.default_rng(seed)
    frames = []
    for _ in range(n_frames):
        cases = []
        for k in range(10):
            centre = (120 + 240 * (k % 5) + rng.uniform(-40, 40), 200 + 400 * (k // 5) + rng.uniform(-60, 60))
            if variant == "frame10_roi28_box200_300":
                cases.append(roi_case(big_plant(rng, centre), rng))
            else:
                plant = random_plant(rng, centre_px=centre, frame_hw=FRAME_HW)
                cases.append((plant, degrade_map(plant_map(plant), rng), plant.box_xyxy_px[:2]))
        frames.append(cases)
    return frames


def evaluate(cases: list[Case], decode: Decoder) -> dict[str, Any]:
    """Time (ms), centre error (frame px) and C_s both ways of one decoder over the cases."""
    ms, errs, c_s, c_s_rev, leaves_ok = [], [], [], [], []
    for plant, m, off in cases:
        t0 = time.perf_counter()
        d = decode(m, off)
        ms.append((time.perf_counter() - t0) * 1e3)
        c = d.centre_px
        errs.append(
            math.inf if c is None else math.hypot(c[0] - plant.centre_px[0], c[1] - plant.centre_px[1])
        )
        c_s.append(skeleton_similarity(d.skeleton_uv_px, plant.segments_px))
        rev = skeleton_similarity(plant.segments_px, d.skeleton_uv_px)
        if math.isfinite(rev):
            c_s_rev.append(rev)
        leaves_ok.append(d.n_leaves == len(plant.segments_px))
    return {
        "ms_p50": _pct(ms, 50),
        "ms_p95": _pct(ms, 95),
        "centre_err_px_p50": _pct(errs, 50),
        "centre_err_px_p95": _pct(errs, 95),
        "c_s_p50": _pct(c_s, 50),
        "c_s_reverse_p50": _pct(c_s_rev, 50),
        "leaves_exact": float(np.mean(leaves_ok)) if leaves_ok else math.nan,
    }


def baseline_decoder(m: Map, off: tuple[int, int]) -> DecodedPlant:
    skel, c = lantuejoul(m)
    return DecodedPlant(
        skeleton_mask=skel,
        segments_px=np.zeros((0, 4), np.float32),
        centre_px=None if c is None else (c[0] + off[0], c[1] + off[1]),
        centre_method="none" if c is None else "centroid",
        offset_uv_px=off,
    )


def decoder_for(params: DecoderParams) -> Decoder:
    def decode(m: Map, off: tuple[int, int]) -> DecodedPlant:
        return decode_instance(m, params=params, offset_uv_px=off)

    return decode


def time_frames(frames: list[list[Case]], params: DecoderParams) -> dict[str, float]:
    ms = []
    for cases in frames:
        maps, offs = [m for _, m, _ in cases], [o for _, _, o in cases]
        t0 = time.perf_counter()
        decode_frame(maps, offs, params=params)
        ms.append((time.perf_counter() - t0) * 1e3)
    return {"ms_p50": _pct(ms, 50), "ms_p95": _pct(ms, 95), "ms_max": max(ms)}


def _res(params: DecoderParams) -> str:
    return "full" if params.max_map_side_px is None else f"cap {params.max_map_side_px}"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0] if __doc__ else None)
    ap.add_argument("--plants", type=int, default=200, help="plants per instance set")
    ap.add_argument("--frames", type=int, default=20, help="10-plant frames per frame set")
    ap.add_argument("--sweep", default="", help="more caps to report, e.g. 64,96,128")
    ap.add_argument("--out", type=Path, default=OUT)
    args = ap.parse_args(argv)
    cv2.setNumThreads(1)
    capped = DecoderParams()
    configs = [DecoderParams(max_map_side_px=None), capped] + [
        DecoderParams(max_map_side_px=int(c)) for c in args.sweep.split(",") if c.strip()
    ]
    decode_instance(np.zeros((10, 10), np.float32))  # warm-up
    rows: list[dict[str, Any]] = []
    header = (
        f"{'set':<26}{'decoder':<10}{'ms p50':>8}{'ms p95':>8}{'ctr p50':>9}{'ctr p95':>9}"
        f"{'C_s':>7}{'C_s rev':>8}{'leaves':>8}"
    )
    print(
        f"per instance (one thread; centre error in frame px; C_s d = 5 px; leaves = exact count)\n{header}"
    )
    for seed, variant in enumerate(("clean", "model_like", "model_like_pixel_noise", "roi28_box200_300")):
        cases = instance_cases(variant, args.plants, seed)
        box_px = [max(m.shape) for _, m, _ in cases]
        decoders: list[tuple[str, Decoder]] = [(_res(p), decoder_for(p)) for p in configs]
        decoders.append(("baseline", baseline_decoder))
        for name, dec in decoders:
            r = {"set": variant, "decoder": name, "n": len(cases), "box_side_px_p50": _pct(box_px, 50)}
            r.update(evaluate(cases, dec))
            rows.append(r)
            print(
                f"{variant:<26}{name:<10}{r['ms_p50']:>8.2f}{r['ms_p95']:>8.2f}{r['centre_err_px_p50']:>9.2f}"
                f"{r['centre_err_px_p95']:>9.2f}{r['c_s_p50']:>7.3f}{r['c_s_reverse_p50']:>8.3f}{r['leaves_exact']:>8.2f}"
            )
    print(
        f"\nper 10-plant 1200x800 frame (decode_frame, one thread)\n{'set':<26}{'decoder':<10}{'ms p50':>8}{'ms p95':>8}{'ms max':>8}"
    )
    frame_rows = []
    for seed, variant in enumerate(("frame10", "frame10_roi28_box200_300"), start=100):
        frames = frame_cases(variant, args.frames, seed)
        for p in configs:
            f = {"set": variant, "decoder": _res(p), "n_frames": len(frames), **time_frames(frames, p)}
            frame_rows.append(f)
            print(f"{variant:<26}{f['decoder']:<10}{f['ms_p50']:>8.1f}{f['ms_p95']:>8.1f}{f['ms_max']:>8.1f}")
    result = {
        "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, cv2.setNumThreads(1)",
        "load_average_1_5_15": os.getloadavg(),
        "when": time.strftime("%Y-%m-%d %H:%M:%S"),
        "opencv": cv2.__version__,
        "params": capped.__dict__,
        "plants": "3-8 leaves >= 25° apart, 40-150 px (80-150 px for the 200-300 px boxes), NSPM σ 12 px, box pad 6 px",
        "instances": rows,
        "frames": frame_rows,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1, default=float))
    print(f"wrote {args.out} (load average {os.getloadavg()[0]:.2f})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
