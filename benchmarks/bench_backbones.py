"""Edge latency of the pretrained EfficientNet-Lite0 body against the shipped MobileNetV3 model, in one run.

    .venv/bin/python benchmarks/bench_backbones.py [--runs 40] [--models A.onnx B.onnx ...]

What the cart pays per frame: ``edge.inference.InferenceEngine.infer`` (letterbox resize +
onnxruntime + mask paste) at 2 threads on 1200×800 frames, score threshold 0 so every model
pastes all its detections (latency depends on the weights only through that count). Rows:

- ``shipped``: edge/models/nutsedge_edge.onnx (v2.1 since 2026-12-18: EfficientNet-Lite0-FPN s16,
  576×384; before, MobileNetV3-Large-FPN at 640×427), the baseline;
- each ``--variants BACKBONE:WxH`` (default: the EfficientNet-Lite0-FPN bodies with and without
  the stride-8 level at 640×427): configs/edge_shipped.toml with that body and input, random
  weights, exported here with fp32 weights (the same heads);
- any ``--models`` given (e.g. edge/models/carrot_weed.onnx).

The models run interleaved, frame by frame, so a noisy machine slows them alike; the ratio to
``shipped`` is the figure to trust, the load average at start and end is recorded beside it.
Goal (issues 12 and 16): p50 ≤ 50 ms.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _report import report

REPO = Path(__file__).resolve().parents[1]
SHIPPED = REPO / "edge" / "models" / "nutsedge_edge.onnx"
GOAL_P50_MS = 50.0


def _export_variant(out: Path, backbone: str, width_px: int, height_px: int) -> Path:
    """configs/edge_shipped.toml with ``backbone`` at ``width_px`` × ``height_px``, random weights."""
    import torch

    from export.pipeline import export_model
    from train.model.builders import build_model
    from train.model.config import BACKBONES, one_of
    from train.training.config import load_config

    torch.manual_seed(0)
    cfg = load_config(REPO / "configs" / "edge_shipped.toml")
    model_cfg = dataclasses.replace(
        cfg.model,
        backbone=one_of(backbone, BACKBONES, "model.backbone"),
        input_width_px=width_px,
        input_height_px=height_px,
    )
    cfg = dataclasses.replace(cfg, model=model_cfg)
    export_model(
        model=build_model(cfg.model).eval(),
        config=cfg,
        config_dict=cfg.to_dict(),
        out=out,
        evaluation={"note": "random weights, latency only"},
        code_version="bench",
    )
    return out


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--runs", type=int, default=40)
    p.add_argument("--models", nargs="*", default=[], help="more ONNX files to time beside the shipped one")
    p.add_argument(
        "--variants",
        nargs="*",
        default=["efficientnet_lite0_fpn:640x427", "efficientnet_lite0_fpn_s16:640x427"],
        help="BACKBONE:WxH bodies to export with random weights and time (the shipped heads)",
    )
    a = p.parse_args()
    from edge.inference import InferenceEngine
    from export.scenes import scene_frame

    load_start = os.getloadavg()
    models: dict[str, Path] = {"shipped": SHIPPED}
    with tempfile.TemporaryDirectory(prefix="bench_backbones_") as tmp_dir:  # the sessions hold the variants
        tmp = Path(tmp_dir)
        for v in a.variants:
            backbone, _, size = v.partition(":")
            w, _, h = size.partition("x")
            name = f"{backbone.removeprefix('efficientnet_')}_{w}x{h}"
            models[name] = _export_variant(tmp / f"{name}.onnx", backbone, int(w), int(h))
        models.update({Path(m).stem: Path(m) for m in a.models})
        engines = {
            k: InferenceEngine(model_path=v, threads=2, score_threshold=0.0) for k, v in models.items()
        }
    frames = [scene_frame((800, 1200), seed=10 + i, n_plants=6).rgb for i in range(8)]
    times: dict[str, list[float]] = {k: [] for k in engines}
    dets: dict[str, list[int]] = {k: [] for k in engines}
    for e in engines.values():  # warm-up
        e.infer(frames[0])
    for i in range(a.runs):
        for k, e in engines.items():
            t0 = time.perf_counter()
            res = e.infer(frames[i % len(frames)])
            times[k].append((time.perf_counter() - t0) * 1e3)
            dets[k].append(len(res.instances))
    base = float(np.median(times["shipped"]))
    rows = []
    for k, ts in times.items():
        p50 = float(np.median(ts))
        rows.append(
            {
                "model": k,
                "input": "x".join(str(v) for v in engines[k].contract.input_hw[::-1]),
                "p50_ms": round(p50, 1),
                "p95_ms": round(float(np.percentile(ts, 95)), 1),
                "ratio_to_shipped": round(p50 / base, 2),
                "detections_mean": round(float(np.mean(dets[k])), 1),
                "goal_p50_ms": GOAL_P50_MS,
            }
        )
    report(
        "backbones",
        rows,
        {"load_average_start": load_start, "load_average_end": os.getloadavg(), "runs": a.runs, "threads": 2},
    )
    print(f"load average start {load_start}, end {os.getloadavg()}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
