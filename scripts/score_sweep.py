"""Precision / recall of an ONNX model over score thresholds (box IoU >= 0.5), to choose the
threshold a model ships with on photos other than its test photos.

    .venv/bin/python scripts/score_sweep.py MODEL.onnx DATASET.json [--thresholds 0.3,0.4,...]

Prints one line a threshold and the one with the best F1 last (what scripts/train_carrot_weed.sh
passes to `nutsedge export --score-threshold`).
"""

from __future__ import annotations

import argparse

import numpy as np

from edge.inference import InferenceEngine
from train.coco import load_coco
from train.evaluate import detection_counts
from train.materials.library import read_rgb


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("model")
    p.add_argument("dataset")
    p.add_argument("--thresholds", default="0.3,0.4,0.5,0.6,0.7,0.8,0.9")
    a = p.parse_args()
    thresholds = [float(t) for t in a.thresholds.split(",")]
    engine = InferenceEngine(model_path=a.model, threads=2, score_threshold=min(thresholds))
    floor = engine.graph_score_floor
    if floor is not None and floor > min(thresholds):
        print(
            f"score_sweep: {a.model} drops detections under {floor:g} inside its graph, so thresholds under it "
            f"would all read as {floor:g}; sweep a file exported with `nutsedge export --box-score-thresh "
            f"{min(thresholds):g}` (an ONNX file exports again with --config, its training config)"
        )
        return 2
    seen = []
    for rec in load_coco(a.dataset, decode_masks=False):
        truth = np.array([i.box_xyxy_px for i in rec.instances], np.float64).reshape(-1, 4)
        found = [(i.box_xyxy_px, i.score) for i in engine.infer(read_rgb(rec.path)).instances]
        seen.append((truth, found))
    best = (-1.0, thresholds[0])
    for t in thresholds:
        tp = fp = fn = 0
        for truth, found in seen:
            boxes = np.array([b for b, s in found if s >= t], np.float64).reshape(-1, 4)
            a_, b_, c_ = detection_counts(truth, boxes)
            tp, fp, fn = tp + a_, fp + b_, fn + c_
        prec = tp / (tp + fp) if tp + fp else 0.0
        rec_ = tp / (tp + fn) if tp + fn else 0.0
        f1 = 2 * prec * rec_ / (prec + rec_) if prec + rec_ else 0.0
        best = max(best, (f1, t))
        print(
            f"threshold {t:.2f}  precision {prec:.3f}  recall {rec_:.3f}  F1 {f1:.3f}  (tp {tp}, fp {fp}, fn {fn})"
        )
    print(f"best F1 {best[0]:.3f} at threshold {best[1]:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
