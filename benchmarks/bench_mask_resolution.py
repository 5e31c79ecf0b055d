"""Does a finer mask pay for itself? (issue 3) The resolution ceiling of the mask head.

Thin leaves (7-13 px wide) in a 200-300 px box are ~1 cell of a 28×28 RoI map. This measures
what each RoI resolution R *can* carry, whatever the training: each plant's exact NSPM (eq. (3))
is reduced to an R×R RoI (cv2.INTER_AREA, like RoIAlign's averaging), optionally degraded like a
model's output (edge of what ``degrade_map`` does at R), pasted back over the box bilinearly
(``edge.skeleton.box_map_from_roi``, as the edge does) and decoded. Reported per R: plant-centre
error p50/p95 (px), C_s both ways (eq. (10), d = 5 px), decode time, and the mask head's
per-detection cost, which grows with R² (torchvision's head: 4 convs at R/2 plus a transposed
conv to R; FLOPs counted from the shipped head widths).

    .venv/bin/python benchmarks/bench_mask_resolution.py [--plants 200] [--resolutions 14,28,56]
-> table on stdout, benchmarks/results/mask_resolution.json.
"""

from __future__ import annotations

import argparse
import itertools
import sys
from pathlib import Path
from typing import Any

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))  # the synthetic plants of the tests
from _report import report
from bench_decoder import FRAME_HW, Case, big_plant, decoder_for, evaluate
from helpers.synthetic_plants import degrade_map, plant_map

from edge.skeleton import DecoderParams, box_map_from_roi

HEAD_CHANNELS = (128, 128)  # configs/edge_shipped.toml mask_head_channels
PREDICTOR_CHANNELS = 128
FPN_CHANNELS = 128


def mask_head_gflop(resolution: int) -> float:
    """Multiply-adds ×2 of the shipped mask head for one detection at RoI resolution R:
    3×3 convs at R/2 over the head widths, a 2×2 stride-2 transposed conv to R, a 1×1 predictor."""
    s = resolution // 2
    chans = (FPN_CHANNELS, *HEAD_CHANNELS)
    convs = sum(9 * cin * cout * s * s for cin, cout in itertools.pairwise(chans))
    deconv = 4 * chans[-1] * PREDICTOR_CHANNELS * s * s
    predictor = PREDICTOR_CHANNELS * 2 * resolution * resolution
    return 2 * (convs + deconv + predictor) / 1e9


def cases_at(resolution: int, n: int, seed: int, degraded: bool) -> list[Case]:
    rng = np.random.default_rng(seed)
    cases = []
    for _ in range(n):
        plant = big_plant(rng, (600.0 + rng.uniform(0, 1), 400.0 + rng.uniform(0, 1)))
        full = plant_map(plant)
        if degraded:
            full = degrade_map(full, rng, roi_px=resolution)
        roi = np.asarray(cv2.resize(full, (resolution, resolution), interpolation=cv2.INTER_AREA), np.float32)
        x0, y0, x1, y1 = plant.box_xyxy_px
        m, off = box_map_from_roi(roi, (float(x0), float(y0), float(x1), float(y1)), FRAME_HW)
        cases.append((plant, m, off))
    return cases


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--plants", type=int, default=200)
    ap.add_argument("--resolutions", default="14,28,56")
    ap.add_argument("--seed", type=int, default=7)
    a = ap.parse_args(argv)
    cv2.setNumThreads(1)
    decode = decoder_for(DecoderParams())
    rows: list[dict[str, Any]] = []
    for degraded in (False, True):
        for r in (int(x) for x in a.resolutions.split(",")):
            ev = evaluate(cases_at(r, a.plants, a.seed, degraded), decode)
            rows.append(
                {
                    "map": "model-like (degrade_map)" if degraded else "exact NSPM",
                    "roi_px": r,
                    "mask_head_gflop_per_detection": round(mask_head_gflop(r), 3),
                    "centre_err_px_p50": round(ev["centre_err_px_p50"], 2),
                    "centre_err_px_p95": round(ev["centre_err_px_p95"], 2),
                    "c_s_p50": round(ev["c_s_p50"], 3),
                    "c_s_reverse_p50": round(ev["c_s_reverse_p50"], 3),
                    "decode_ms_p50": round(ev["ms_p50"], 2),
                }
            )
    report("mask_resolution", rows, {"plants": a.plants, "box_px": "200-300 (longer side)"})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
