"""Frame-to-instances latency and peak memory of the edge model (issue 5), against baselines, in one run.

    .venv/bin/python benchmarks/bench_inference.py [--runs 20] [--r50-runs 5] [--checkpoint PATH]

Rows (each measured in its own subprocess so its peak RSS is its own; 1200×800 RGB frames):

1. the edge model (configs/edge_kl_mbv3.toml, MobileNetV3-Large-FPN, 640×427) exported by
   export.pipeline and run by edge.inference.InferenceEngine: resize + onnxruntime + paste, at
   2 threads (the target: <= 70 ms p50) and at 1 thread;
2. the same model in torch eager (same preprocess and paste);
3. torchvision Mask R-CNN R50-FPN eager at 1200×800, the paper's configuration (paste in torch).

Untrained weights (random, or --checkpoint): latency does not depend on the weights except
through the number of detections, so every model runs with box_score_thresh = 0 and emits
exactly its detections_per_img (edge 10, R50 100) on every frame; the edge engine runs with
score_threshold 0 so it pastes all of them.

Then the optional speed-ups (graph optimisation levels, static QDQ int8, fp16 weight storage),
each with its drift against the fp32 file, and onnxruntime's profiler by op type. The machine is
shared: the load average at the start and end is recorded with the results.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _report import report

REPO = Path(__file__).resolve().parents[1]
EDGE_TOML = REPO / "configs" / "edge_kl_mbv3.toml"
FRAME_HW = (800, 1200)
TARGET_P50_MS = 70.0


def _peak_rss_mb() -> float:
    """This process's peak resident memory (VmHWM; ru_maxrss would carry the parent's over exec)."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return float(line.split()[1]) / 1024.0
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _frames(n: int) -> list[np.ndarray]:
    from export.scenes import scene_frame

    return [scene_frame(FRAME_HW, seed=10 + i, n_plants=6).rgb for i in range(n)]


def _stats(times_ms: list[float]) -> dict[str, float]:
    from export.speedups import percentiles

    return percentiles(times_ms)


def row_edge_ort(model: Path, runs: int, threads: int, spinning: bool) -> dict[str, Any]:
    from edge.inference import InferenceEngine
    from export.speedups import make_session

    engine = InferenceEngine(model_path=model, threads=threads, score_threshold=0.0)
    if not spinning:  # the engine as it is, with one session option changed
        engine.session = make_session(model, threads=threads, spinning=False)
    frames = _frames(4)
    for f in frames[:2]:
        engine.infer(f)
    total, ort_ms, paste, n_inst = [], [], [], []
    for i in range(runs):
        t0 = time.perf_counter()
        res = engine.infer(frames[i % len(frames)])
        total.append((time.perf_counter() - t0) * 1e3)
        ort_ms.append(res.timings_ms["onnxruntime"])
        paste.append(res.timings_ms["paste"] + res.timings_ms["preprocess"])
        n_inst.append(len(res.instances))
    assert "torch" not in sys.modules, "the edge path must not import torch"
    s = _stats(total)
    return {
        "model": f"edge MobileNetV3-FPN ORT, {threads} thr" + ("" if spinning else ", no spin"),
        "input": "640x427",
        "p50_ms": s["p50_ms"],
        "p95_ms": s["p95_ms"],
        "model_p50_ms": float(np.median(ort_ms)),
        "resize_paste_p50_ms": float(np.median(paste)),
        "instances": float(np.mean(n_inst)),
        "peak_rss_mb": _peak_rss_mb(),
    }


def _edge_torch_module(checkpoint: str | None) -> Any:
    from export.wrapper import EdgeExportModule

    model, cfg = _edge_model(checkpoint)
    return EdgeExportModule(model=model, input_hw=(cfg.model.input_height_px, cfg.model.input_width_px))


def _edge_model(checkpoint: str | None) -> tuple[Any, Any]:
    import torch

    from train.model.builders import build_model
    from train.training.config import load_config

    if checkpoint:
        from export.checkpoint_io import load_trained

        loaded = load_trained(Path(checkpoint))
        model, cfg = loaded.model, loaded.config
    else:
        cfg = load_config(EDGE_TOML)
        torch.manual_seed(0)
        model = build_model(cfg.model)
    model.roi_heads.score_thresh = 0.0  # always detections_per_img: comparable mask-head cost
    return model.eval(), cfg


def row_edge_torch(checkpoint: str | None, runs: int, threads: int) -> dict[str, Any]:
    import cv2
    import torch

    from edge.skeleton import box_map_from_roi
    from export.scenes import to_input

    torch.set_num_threads(threads)
    module = _edge_torch_module(checkpoint)
    ih, iw = module.input_hw
    frames = _frames(4)

    def once(frame: np.ndarray) -> int:
        x = to_input(np.asarray(cv2.resize(frame, (iw, ih), interpolation=cv2.INTER_AREA), np.uint8))
        with torch.no_grad():
            boxes, _scores, _labels, masks = module(torch.from_numpy(x))
        scale = np.array([FRAME_HW[1] / iw, FRAME_HW[0] / ih] * 2, np.float32)
        b = boxes.numpy() * scale
        m = masks.numpy()
        return sum(box_map_from_roi(m[i, 0], b[i], FRAME_HW)[0].size > 0 for i in range(len(b)))

    for f in frames[:2]:
        once(f)
    times, n = [], []
    for i in range(runs):
        t0 = time.perf_counter()
        n.append(once(frames[i % len(frames)]))
        times.append((time.perf_counter() - t0) * 1e3)
    s = _stats(times)
    return {
        "model": f"edge MobileNetV3-FPN torch eager, {threads} thr",
        "input": "640x427",
        "p50_ms": s["p50_ms"],
        "p95_ms": s["p95_ms"],
        "instances": float(np.mean(n)),
        "peak_rss_mb": _peak_rss_mb(),
    }


def row_r50(runs: int, threads: int) -> dict[str, Any]:
    import torch
    from torchvision.models.detection import maskrcnn_resnet50_fpn

    torch.set_num_threads(threads)
    model = maskrcnn_resnet50_fpn(
        weights=None, weights_backbone=None, box_score_thresh=0.0, min_size=800, max_size=1333
    ).eval()
    frames = _frames(2)
    tensors = [torch.from_numpy(f).permute(2, 0, 1).float() / 255.0 for f in frames]
    with torch.no_grad():
        model([tensors[0]])
        times, n = [], []
        for i in range(runs):
            t0 = time.perf_counter()
            out = model([tensors[i % 2]])[0]
            times.append((time.perf_counter() - t0) * 1e3)
            n.append(int(out["masks"].shape[0]))
    s = _stats(times)
    return {
        "model": f"torchvision Mask R-CNN R50-FPN eager, {threads} thr",
        "input": "1200x800",
        "p50_ms": s["p50_ms"],
        "p95_ms": s["p95_ms"],
        "instances": float(np.mean(n)),
        "peak_rss_mb": _peak_rss_mb(),
    }


def _child(args: argparse.Namespace) -> int:
    if args.row == "edge_ort":
        row = row_edge_ort(Path(args.model), args.runs, args.threads, not args.no_spin)
    elif args.row == "edge_torch":
        row = row_edge_torch(args.checkpoint, args.runs, args.threads)
    else:
        row = row_r50(args.runs, args.threads)
    print("ROW " + json.dumps(row))
    return 0


def _spawn(
    row: str, runs: int, threads: int, model: Path | None, checkpoint: str | None, *, spinning: bool = True
) -> dict[str, Any]:
    cmd = [sys.executable, __file__, "--row", row, "--runs", str(runs), "--threads", str(threads)]
    if not spinning:
        cmd.append("--no-spin")
    if model is not None:
        cmd += ["--model", str(model)]
    if checkpoint:
        cmd += ["--checkpoint", checkpoint]
    # PASSIVE: with spinning OpenMP waits, 2 torch threads on this loaded 2-core machine ran 60x slower.
    env = dict(os.environ, OMP_NUM_THREADS=str(threads), OMP_WAIT_POLICY="PASSIVE")
    out = subprocess.run(cmd, capture_output=True, text=True, env=env, check=False)
    lines = [ln for ln in out.stdout.splitlines() if ln.startswith("ROW ")]
    if out.returncode != 0 or not lines:
        raise RuntimeError(f"{row} failed:\n{out.stderr[-3000:]}")
    result: dict[str, Any] = json.loads(lines[-1][4:])
    return result


def export_edge(out: Path, checkpoint: str | None) -> Any:
    import torch

    from export.pipeline import export_model

    torch.set_num_threads(1)
    model, cfg = _edge_model(checkpoint)
    cfg = dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, box_score_thresh=0.0))
    return export_model(model=model, config=cfg, config_dict=cfg.to_dict(), out=out, code_version="benchmark")


def speedups(src: Path, work: Path, runs: int) -> tuple[list[dict[str, Any]], dict[str, float]]:
    from export.parity import compare_outputs
    from export.scenes import calibration_frames, parity_frames, scene_frame, to_input
    from export.speedups import (
        fp16_weights,
        latency_ms,
        make_session,
        profile_by_op_type,
        quantize_static_qdq,
    )

    x = to_input(scene_frame((427, 640), seed=3, n_plants=6).rgb)
    ref_sess = make_session(src, threads=2, level="all")
    checks = parity_frames((427, 640))
    names = [o.name for o in ref_sess.get_outputs()]

    def drift(sess: Any) -> dict[str, Any]:
        worst = {"max_box_diff_px": 0.0, "max_score_diff": 0.0, "max_mask_diff": 0.0, "unmatched": 0}
        for f in checks:
            xi = to_input(f.rgb)
            a = dict(zip(names, ref_sess.run(names, {"image": xi}), strict=True))
            b = dict(zip(names, sess.run(names, {"image": xi}), strict=True))
            r = compare_outputs(f.name, a, b, score_thresh=0.0)
            worst["max_box_diff_px"] = max(worst["max_box_diff_px"], r.max_box_diff_px)
            worst["max_score_diff"] = max(worst["max_score_diff"], r.max_score_diff)
            worst["max_mask_diff"] = max(worst["max_mask_diff"], r.max_mask_diff)
            worst["unmatched"] += r.n_torch - r.matched
        return worst

    rows: list[dict[str, Any]] = []
    variants: list[tuple[str, Path, str]] = [
        (f"fp32 level={lv}", src, lv) for lv in ("basic", "extended", "all")
    ]
    t0 = time.perf_counter()
    q = quantize_static_qdq(src, work / "int8_qdq.onnx", frames=calibration_frames((427, 640), count=16))
    quant_s = time.perf_counter() - t0
    variants.append((f"static int8 QDQ (16 frames, {quant_s:.0f} s)", q, "all"))
    variants.append(("fp16 weight storage", fp16_weights(src, work / "fp16w.onnx"), "all"))
    for name, path, level in variants:
        for threads in (2, 1):
            sess = make_session(path, threads=threads, level=level, spinning=False)
            lat = latency_ms(sess, x, runs=runs)
            rows.append(
                {
                    "variant": name,
                    "threads": threads,
                    "p50_ms": lat["p50_ms"],
                    "p95_ms": lat["p95_ms"],
                    "size_mb": path.stat().st_size / 1e6,
                    **drift(sess),
                }
            )
    prof = profile_by_op_type(src, x, threads=1, prefix=str(work / "prof"))
    return rows, prof


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--runs", type=int, default=20)
    ap.add_argument("--r50-runs", type=int, default=5)
    ap.add_argument("--checkpoint", default=None, help="a trained edge checkpoint (default: random weights)")
    ap.add_argument("--row", choices=("edge_ort", "edge_torch", "r50"), help=argparse.SUPPRESS)
    ap.add_argument("--threads", type=int, default=2, help=argparse.SUPPRESS)
    ap.add_argument("--model", default=None, help=argparse.SUPPRESS)
    ap.add_argument("--no-spin", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.row:
        return _child(args)
    load_start = os.getloadavg()
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        model = work / "edge.onnx"
        exp = export_edge(model, args.checkpoint)
        print(f"exported {model} ({model.stat().st_size / 1e6:.1f} MB), parity:\n{exp.parity.summary()}\n")
        rows = [
            _spawn("edge_ort", args.runs, 2, model, None),
            _spawn("edge_ort", args.runs, 2, model, None, spinning=False),
            _spawn("edge_ort", args.runs, 1, model, None),
            _spawn("edge_torch", args.runs, 2, None, args.checkpoint),
            _spawn("edge_torch", args.runs, 1, None, args.checkpoint),
            _spawn("r50", args.r50_runs, 2, None, None),
        ]
        base = rows[0]["p50_ms"]
        for r in rows:
            r["x_edge_ort_2thr"] = r["p50_ms"] / base
        speed_rows, prof = speedups(model, work, runs=min(args.runs, 15))
        report("inference_speedups", speed_rows)
    load_end = os.getloadavg()
    total_ms = sum(prof.values())
    print(f"\nonnxruntime profiler, 1 thread, ms per run by op type (sum {total_ms:.1f} ms):")
    for op, ms in list(prof.items())[:12]:
        print(f"  {op:<20} {ms:7.2f}  {100 * ms / total_ms:5.1f} %")
    for r in rows[:3]:
        verdict = "met" if r["p50_ms"] <= TARGET_P50_MS else "NOT met"
        print(f"target p50 <= {TARGET_P50_MS} ms (inference + paste), {r['model']}: {verdict}")
    print(f"load average at start {load_start}, at end {load_end} (the machine is shared)")
    report(
        "inference",
        rows,
        extra={
            "speedups": speed_rows,
            "profile_ms_by_op": prof,
            "target_p50_ms": TARGET_P50_MS,
            "load_average_start_end": [load_start, load_end],
            "weights": args.checkpoint or "random (configs/edge_kl_mbv3.toml), box_score_thresh 0",
        },
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
