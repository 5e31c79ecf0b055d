"""``nutsedge eval MODEL.onnx --data DATASET.json``: the paper's metrics for a model on a test set.

    nutsedge eval edge/models/nutsedge_edge.onnx --data data/ds-test/annotations.json \\
        [--out eval.json] [--review-dir DIR] [--limit N] [--threads 2] [--category NAME]
    nutsedge eval baseline:exg-otsu --data data/cw/test.json      # the colour-index baseline
"""

from __future__ import annotations

import argparse
import io
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from edge.config_schema import CENTRE_SOURCES, PEAK_BLENDS
from edge.inference import ModelError
from train.coco import DatasetError

if TYPE_CHECKING:
    from collections.abc import Callable

    import numpy as np

    from edge.config_schema import CentreSource, PeakBlend
    from train.evaluate import EvalResult


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(
        prog="nutsedge eval", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument(
        "model",
        help="ONNX model with the nutsedge contract (export a checkpoint with `nutsedge export`), or a "
        "baseline: 'baseline:exg-otsu' (colour index + Otsu + connected components) or 'baseline:green'",
    )
    p.add_argument("--category", help="the dataset category to evaluate (when it has several)")
    p.add_argument("--data", required=True, help="COCO dataset JSON (train/coco.py contract)")
    p.add_argument("--out", help="write the table and per-image rows as JSON here")
    p.add_argument("--review-dir", help="write the inconsistent cases R_c as a review folder (III-C.2)")
    p.add_argument("--limit", type=int, default=0, help="only the first N images")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--no-progress", action="store_true", help="no progress line on stderr")
    p.add_argument(
        "--centre-source",
        choices=CENTRE_SOURCES,
        default="peak",
        help="the centre a model with a centre head is scored by (as the edge's model.centre_source): "
        "peak (the edge's default spray point: --peak-weight of the way from --peak-blend's point to "
        "the centre-map peak each detection holds, that point where none), mean (halfway between head "
        "and decoder), model (the head alone) or decoder",
    )
    p.add_argument(
        "--peak-weight",
        type=float,
        default=0.75,
        help="with --centre-source peak: 1 = the peak itself, 0 = --peak-blend's point (the edge's model.peak_weight)",
    )
    p.add_argument(
        "--peak-blend",
        choices=PEAK_BLENDS,
        default="model",
        help="with --centre-source peak: the point blended with the peak (the edge's model.peak_blend)",
    )
    a = p.parse_args(argv)
    if not 0 <= a.peak_weight <= 1:
        print(f"nutsedge eval: --peak-weight: in [0, 1], got {a.peak_weight}", file=sys.stderr)
        return 2
    from train.evaluate import format_table, write_result

    baselines = ("baseline:exg-otsu", "baseline:green")
    if a.model.startswith("baseline:") and a.model not in baselines:
        print(f"nutsedge eval: {a.model}: unknown baseline; one of {', '.join(baselines)}", file=sys.stderr)
        return 2
    if not a.model.startswith("baseline:") and Path(a.model).suffix != ".onnx":
        print(
            f"nutsedge eval: {a.model}: give an .onnx file (export a checkpoint first: `nutsedge export CKPT --out m.onnx`)",
            file=sys.stderr,
        )
        return 2
    try:
        result = _evaluate_with_progress(
            a.model,
            a.data,
            threads=a.threads,
            limit=a.limit,
            category=a.category,
            show=not a.no_progress,
            centre_source=a.centre_source,
            peak_weight=a.peak_weight,
            peak_blend=a.peak_blend,
        )
    except (ModelError, DatasetError, ValueError, OSError) as exc:
        print(f"nutsedge eval: {exc}", file=sys.stderr)
        return 2
    print(format_table(result.table))
    if a.out:
        print(f"written {write_result(result, a.out)}")
    if a.review_dir:
        from train.review import review_inputs, write_review

        items = []
        for ev, (path, human, model) in zip(result.evals, result.inputs, strict=True):
            items.extend(review_inputs(ev, image_path=path, human=human, model=model))
        print(f"review: {write_review(Path(a.review_dir), items)}")
    return 0


def _evaluate_with_progress(
    model: str,
    data: str,
    *,
    threads: int,
    limit: int,
    category: str | None,
    show: bool,
    centre_source: CentreSource = "peak",
    peak_weight: float = 0.75,
    peak_blend: PeakBlend = "model",
) -> EvalResult:
    """``evaluate`` over the edge's InferenceEngine (or a baseline detector), with a progress
    line (one tick an image)."""
    from edge.inference import InferenceEngine, InferenceResult
    from train.coco import load_coco
    from train.evaluate import evaluate
    from train.metrics import EvalParams
    from train.progress import Progress

    detect: Callable[[np.ndarray], InferenceResult]
    if model.startswith("baseline:"):
        from edge.sim.green import ExgOtsuDetector, GreenThresholdDetector

        detect = (ExgOtsuDetector() if model == "baseline:exg-otsu" else GreenThresholdDetector()).infer
    else:
        detect = InferenceEngine(model_path=model, threads=threads).infer
    n = len(load_coco(data, decode_masks=False, category=category))
    total = min(n, limit) if limit else n
    with Progress(total, "eval", stream=None if show else io.StringIO()) as bar:

        def infer(rgb: np.ndarray) -> InferenceResult:
            result = detect(rgb)
            bar.update(1, detections=len(result.instances))
            return result

        return evaluate(
            infer,
            data,
            limit=limit,
            category=category,
            params=EvalParams(centre_source=centre_source, peak_weight=peak_weight, peak_blend=peak_blend),
        )


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
