"""The edge's mask-aware duplicate removal (``edge.inference.mask_nms``) against the version it
replaced (both masks of every pair drawn on the pair's union box), on the same detections, in one
run.

    .venv/bin/python benchmarks/bench_mask_nms.py [--models A.onnx B.onnx ...] [--repeats 30]

Each model runs at score threshold 0 on the 1200 × 800 scenes bench_backbones uses, so every
detection of the graph reaches the duplicate removal (its worst case); both functions then run
alternately over the same instances, and must keep the same ones. Writes
benchmarks/results/mask_nms.json.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _report import report

REPO = Path(__file__).resolve().parents[1]


def union_box_mask_nms(instances: list, *, iou_thresh: float, prob_thresh: float) -> list:
    """``mask_nms`` as it was until 2026-12-18: each pair's masks drawn on their union box."""
    order = sorted(range(len(instances)), key=lambda k: -instances[k].score)
    kept: list[int] = []
    for k in order:
        a = instances[k]
        duplicate = False
        for j in kept:
            b = instances[j]
            x0, y0 = min(a.offset_uv_px[0], b.offset_uv_px[0]), min(a.offset_uv_px[1], b.offset_uv_px[1])
            x1 = max(a.offset_uv_px[0] + a.prob_box.shape[1], b.offset_uv_px[0] + b.prob_box.shape[1])
            y1 = max(a.offset_uv_px[1] + a.prob_box.shape[0], b.offset_uv_px[1] + b.prob_box.shape[0])
            ma = np.zeros((y1 - y0, x1 - x0), bool)
            mb = np.zeros_like(ma)
            ua, va = a.offset_uv_px[0] - x0, a.offset_uv_px[1] - y0
            ub, vb = b.offset_uv_px[0] - x0, b.offset_uv_px[1] - y0
            ma[va : va + a.prob_box.shape[0], ua : ua + a.prob_box.shape[1]] = a.prob_box > prob_thresh
            mb[vb : vb + b.prob_box.shape[0], ub : ub + b.prob_box.shape[1]] = b.prob_box > prob_thresh
            union = np.count_nonzero(ma | mb)
            if union and np.count_nonzero(ma & mb) / union > iou_thresh:
                duplicate = True
                break
        if not duplicate:
            kept.append(k)
    return [instances[k] for k in sorted(kept)]


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument(
        "--models",
        nargs="*",
        default=[
            str(REPO / "edge" / "models" / "nutsedge_edge.onnx"),
            str(REPO / "edge" / "models" / "carrot_weed.onnx"),
        ],
    )
    p.add_argument("--repeats", type=int, default=30)
    a = p.parse_args()
    from edge.inference import InferenceEngine, mask_nms
    from export.scenes import scene_frame

    load_start = os.getloadavg()
    frames = [scene_frame((800, 1200), seed=10 + i, n_plants=6).rgb for i in range(4)]
    rows = []
    for path in a.models:
        engine = InferenceEngine(model_path=path, threads=2, score_threshold=0.0)
        engine.mask_nms_iou = None  # the instances before duplicate removal
        sets = [list(engine.infer(f).instances) for f in frames]
        t_old: list[float] = []
        t_new: list[float] = []
        for _ in range(a.repeats):
            for inst in sets:
                t0 = time.perf_counter()
                before = union_box_mask_nms(inst, iou_thresh=0.5, prob_thresh=0.5)
                t1 = time.perf_counter()
                now = mask_nms(inst, iou_thresh=0.5, prob_thresh=0.5)
                t2 = time.perf_counter()
                if [id(i) for i in before] != [id(i) for i in now]:
                    raise SystemExit(f"{path}: the two functions kept different instances")
                t_old.append((t1 - t0) * 1e3)
                t_new.append((t2 - t1) * 1e3)
        rows.append(
            {
                "model": Path(path).stem,
                "detections_per_frame": round(float(np.mean([len(s) for s in sets])), 2),
                "union_box_p50_ms": round(float(np.median(t_old)), 3),
                "overlap_only_p50_ms": round(float(np.median(t_new)), 3),
                "ratio": round(float(np.median(t_new) / np.median(t_old)), 3),
            }
        )
    report("mask_nms", rows, {"load_average_start": load_start, "load_average_end": os.getloadavg()})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
