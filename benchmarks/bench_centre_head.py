"""Per-frame plant-centre error: the model's centre head against the skeleton decoder's centre,
on the same detections (issue 16, item 3).

    .venv/bin/python benchmarks/bench_centre_head.py --model edge/models/nutsedge_edge.onnx
        [--model runs/models/other.onnx ...] [--data data/ds-test-own/annotations.json ...]
        [--name centre_head] [--limit 0]

For every model and set: each image is inferred once (onnxruntime, 2 threads); every true plant
whose best box (IoU ≥ 0.5, as ``nutsedge eval``) was found gets the distance from its true
centre to (a) the decoder's centre (edge/skeleton: where the decoded leaves meet, the model's
centre head ignored), (b) the head's centre (the ``centres`` output; absent for a model
without the head), (c) their mean (the edge's default spray point, ``model.centre_source =
"mean"``; the head's alone where the decoder finds none), and, for scale, (d) the box centre. Rows give p50 / p90 / p95 in frame px,
for all plants and for plants whose box touches the image edge (cut plants) and those that do
not. Writes benchmarks/results/NAME.json.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _report import report

REPO = Path(__file__).resolve().parents[1]


def _pcts(errs: list[float]) -> dict[str, float | None]:
    if not errs:
        return {"p50": None, "p90": None, "p95": None}
    a = np.asarray(errs)
    return {f"p{q}": round(float(np.percentile(a, q)), 1) for q in (50, 90, 95)}


def measure(model: str, data: str, limit: int = 0) -> list[dict[str, Any]]:
    from edge.inference import InferenceEngine
    from edge.skeleton import decode_instance
    from edge.targets import spray_point_px
    from train.coco import load_coco
    from train.materials.library import read_rgb
    from train.metrics.matching import box_iou_matrix

    engine = InferenceEngine(model_path=model, threads=2)
    errs: dict[tuple[str, str], list[float]] = {}
    records = load_coco(data)
    for rec in records[:limit] if limit else records:
        rgb = read_rgb(rec.path)
        res = engine.infer(rgb)
        if not res.instances:
            continue
        tb = np.array([i.box_xyxy_px for i in rec.instances], np.float64).reshape(-1, 4)
        pb = np.array([m.box_xyxy_px for m in res.instances], np.float64).reshape(-1, 4)
        iou = box_iou_matrix(tb, pb)
        for i, t in enumerate(rec.instances):
            j = int(np.argmax(iou[i]))
            if iou[i, j] < 0.5 or t.center_px is None:
                continue
            m = res.instances[j]
            b = t.box_xyxy_px
            cut = (
                "cut"
                if b[0] <= 1 or b[1] <= 1 or b[2] >= rec.width - 1 or b[3] >= rec.height - 1
                else "whole"
            )
            dec = decode_instance(m.prob_box, offset_uv_px=m.offset_uv_px, score=m.score).centre_px
            bb = m.box_xyxy_px
            found = {
                "decoder": dec,
                "head": m.centre_px,
                # The edge's default spray point (model.centre_source = "mean").
                "mean": spray_point_px(m.centre_px, dec, "mean") if m.centre_px is not None else None,
                "box centre": ((bb[0] + bb[2]) / 2, (bb[1] + bb[3]) / 2),
            }
            for source, c in found.items():
                if c is None:
                    continue
                err_px = float(np.hypot(c[0] - t.center_px[0], c[1] - t.center_px[1]))
                for part in ("all", cut):
                    errs.setdefault((source, part), []).append(err_px)
    rows = []
    for (source, part), e in sorted(errs.items(), key=lambda kv: (kv[0][1], kv[0][0])):
        rows.append(
            {
                "model": Path(model).name,
                "data": Path(data).parent.name,
                "centre": source,
                "plants": part,
                "n": len(e),
                **_pcts(e),
            }
        )
    return rows


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--model", action="append", default=[])
    p.add_argument("--data", action="append", default=[])
    p.add_argument("--name", default="centre_head")
    p.add_argument("--limit", type=int, default=0, help="first N images of each set (0 = all)")
    a = p.parse_args()
    models = a.model or [str(REPO / "edge" / "models" / "nutsedge_edge.onnx")]
    sets = a.data or [str(REPO / "data" / "ds-test-own" / "annotations.json")]
    for d in sets:
        if not Path(d).is_file():
            raise SystemExit(
                f"{d}: no such test set; make the default ones with DATA_ONLY=1 scripts/train_edge_v2.sh"
            )
    load = os.getloadavg()
    rows = [r for m in models for d in sets for r in measure(m, d, a.limit)]
    report(a.name, rows, {"load_average": load, "models": models, "data": sets})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
