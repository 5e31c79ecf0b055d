"""End-to-end edge loop on this machine: simulated camera (real time) over the demo field ->
model -> decoder -> ground -> association -> MAVLink to the simulated autopilot -> journal and
Rerun. Every case runs the same ``edge.daemon.Daemon`` in its own process (so peak memory
is its own); only the detector differs.

    .venv/bin/python benchmarks/bench_edge.py [--frames 60] [--model edge/models/nutsedge_edge.onnx]
        [--checkpoint RUN_OR_PT] [--r50-frames 6] [--camera-fps 30 10] [--repeats 1]
        [--candidate NEW.onnx]

The camera runs at each ``--camera-fps`` (default 30, the daemon's default, and 10). At 30 fps
the loop cannot take every frame: the grabber hands it the newest (``frames_skipped`` counts the
rest), so ``fps`` is what the loop sustains. At 10 fps the loop waits for frames, and ``fps``
is capped at the camera's. The simulated camera renders only the frames the loop takes
(grab/retrieve, edge/capture.py); two more cases repeat the first rate (with Rerun on) with a
camera that renders every frame it produces (``sim_render = every grab``: what a camera that
costs CPU per frame would do to the loop), and with glibc's own (dynamic) mmap threshold instead
of the fixed one `nutsedge run` sets (edge/memory.py), and with the loop taking the newest frame
however old (``camera.fresh_frame_periods = 1``) instead of waiting for the next one when the
newest has waited over half a period (the default). ``--repeats N`` runs those ONNX cases N
times, interleaved, and adds their medians (runs on this machine vary by ±20 %).

Cases: the shipped ONNX model with Rerun off and with the default rotating recording; the same
light model in torch eager (when --checkpoint is given); torchvision Mask R-CNN R50-FPN eager at
1200×800 (the paper's stack; random weights, always 10 detections, so the mask head does the
same work as a trained model's). ``--candidate NEW.onnx`` runs every ONNX case again with that
model right after the same case with ``--model`` (interleaved, so a noisy machine slows both
alike; ``latency_vs_shipped`` and ``fps_vs_shipped`` compare each row with the first row, and
with ``--repeats`` the medians are per model). Writes benchmarks/results/edge.json.
"""

from __future__ import annotations

import argparse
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


def torch_detector(kind: str, checkpoint: str | None) -> Any:
    import torch
    import torchvision

    from edge.inference import Detector
    from export.wrapper import EdgeExportModule

    torch.set_num_threads(2)
    if kind == "r50":
        model = torchvision.models.detection.maskrcnn_resnet50_fpn(
            weights=None, weights_backbone=None, box_score_thresh=0.0, box_detections_per_img=10
        ).eval()
        input_hw = (800, 1200)
    else:
        from export.checkpoint_io import load_trained

        loaded = load_trained(Path(str(checkpoint)))
        model = loaded.model.eval()
        input_hw = (loaded.config.model.input_height_px, loaded.config.model.input_width_px)
    module = EdgeExportModule(model=model, input_hw=input_hw).eval()

    class TorchDetector(Detector):
        runtime_name = "torch_eager"

        def __init__(self) -> None:
            self.input_hw = input_hw
            self.score_threshold = 0.0
            self.mask_nms_iou = None

        def run(self, x: np.ndarray) -> dict[str, np.ndarray]:
            with torch.inference_mode():
                out = module(torch.from_numpy(x))
            return dict(zip(module.output_names, (t.numpy() for t in out), strict=True))

    return TorchDetector()


def run_case(args: argparse.Namespace) -> dict[str, Any]:
    from edge.config import load_config
    from edge.daemon import Daemon
    from edge.memory import fix_mmap_threshold

    if not args.glibc_mmap:
        fix_mmap_threshold()  # as `nutsedge run` does
    if args.eager_sim:
        from edge.sim.camera import SimCamera

        SimCamera.develop_on_retrieve = False

    sets = [
        f"camera.fps={args.camera_fps[0]}",
        "sim.realtime=true",
        f"run.max_frames={args.frames}",
        f"rerun.spec={json.dumps(args.rerun)}",
        f"rerun.image_every_n={args.rerun_image_every_n}",
        "run.log_json=true",
    ]
    if args.newest_always:
        sets.append("camera.fresh_frame_periods=1")
    if args.model:
        sets.append(f"model.path={json.dumps(args.model)}")
    engine = None if args.case == "onnx" else torch_detector(args.case, args.checkpoint)
    cfg = load_config(None, sets)
    with tempfile.TemporaryDirectory() as tmp:
        cpu0 = time.process_time()
        wall0 = time.perf_counter()
        daemon = Daemon(config=cfg, run_dir=Path(tmp) / "run", engine=engine)
        summary = daemon.run()
        cpu = time.process_time() - cpu0
        wall = time.perf_counter() - wall0
        rec_bytes = sum(Path(p).stat().st_size for p in summary.get("recording", []) if Path(p).exists())
        score = _score(daemon, cfg, summary)
    return {
        **{
            k: summary[k]
            for k in ("frames", "fps", "latency_ms_p50", "latency_ms_p95", "targets_sent", "detections")
        },
        "stage_ms_p50": summary.get("stage_ms_p50", {}),
        "cpu_share": round(cpu / wall / (os.cpu_count() or 1), 3),
        "peak_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
        "recording_mb": round(rec_bytes / 1e6, 2),
        "frames_skipped": daemon.parts.grabber.stats.replaced if daemon.parts.grabber else None,
        "waits_for_fresh": daemon.parts.grabber.stats.waited_for_fresh if daemon.parts.grabber else None,
        **score,
    }


def _score(daemon: Any, cfg: Any, summary: dict[str, Any]) -> dict[str, Any]:
    """The simulated sprayer's score against the demo field's truth (the daemon's own)."""
    sc = summary.get("spray_score") or {}
    keys = ("plants", "hit", "missed", "false_sprays", "herbicide_pct", "false_targets")
    return {f"spray_{k}": sc.get(k) for k in keys}


def _medians_over_repeats(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per case (all but the figures), the median of fps, latency and memory over its repeats."""
    keys = ("detector", "rerun", "camera_fps", "sim_render", "mmap_threshold", "frame_taken")
    figures = ("fps", "latency_ms_p50", "latency_ms_p95", "peak_rss_mb", "cpu_share")
    groups: dict[tuple[Any, ...], list[dict[str, Any]]] = {}
    for r in rows:
        groups.setdefault(tuple(r[k] for k in keys), []).append(r)
    return [
        {
            **dict(zip(keys, key, strict=True)),
            "runs": len(rs),
            **{f: round(float(np.median([r[f] for r in rs])), 3) for f in figures},
        }
        for key, rs in groups.items()
    ]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--r50-frames", type=int, default=6)
    ap.add_argument("--model", default="")
    ap.add_argument("--candidate", default="", help="a second ONNX model, each ONNX case run beside --model")
    ap.add_argument("--checkpoint", help="training run or .pt of the shipped model, for the torch-eager case")
    ap.add_argument("--camera-fps", type=float, nargs="+", default=[30.0, 10.0])
    ap.add_argument("--glibc-mmap", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--eager-sim", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--newest-always", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--repeats", type=int, default=1, help="run the ONNX cases this many times, interleaved")
    ap.add_argument("--rerun-image-every-n", type=int, default=1, help="rerun.image_every_n of the cases")
    ap.add_argument("--case", help=argparse.SUPPRESS)
    ap.add_argument("--rerun", default="off", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.case:
        print(json.dumps(run_case(args)))
        return 0
    fps0 = args.camera_fps[0]
    onnx_cases = [
        ("onnx", rerun, args.frames, fps, "") for fps in args.camera_fps for rerun in ("off", "default")
    ]
    # The first camera rate again with a simulated camera that renders every frame it produces
    # (as before the grab/retrieve split), and with glibc's own dynamic mmap threshold instead
    # of the fixed one `nutsedge run` sets (edge/memory.py): what each of those costs.
    onnx_cases.append(("onnx", "default", args.frames, fps0, "eager_sim"))
    onnx_cases.append(("onnx", "default", args.frames, fps0, "glibc_mmap"))
    # ... and with the loop taking the newest frame however long it has waited
    # (camera.fresh_frame_periods = 1, as before 2026-12-20) instead of passing over a stale one.
    onnx_cases.append(("onnx", "default", args.frames, fps0, "newest_always"))
    models = [args.model] + ([args.candidate] if args.candidate else [])
    cases = [(rep, *c, m) for rep in range(args.repeats) for c in onnx_cases for m in models]
    if args.checkpoint:
        cases.append((0, "light_torch", "off", max(args.frames // 3, 5), fps0, "", args.model))
    if args.r50_frames:
        cases.append((0, "r50", "off", args.r50_frames, fps0, "", args.model))
    rows = []
    for repeat, case, rerun, frames, camera_fps, variant, model in cases:
        cmd = [
            sys.executable,
            __file__,
            "--case",
            case,
            "--rerun",
            rerun,
            "--frames",
            str(frames),
            "--model",
            model,
            "--camera-fps",
            str(camera_fps),
            "--rerun-image-every-n",
            str(args.rerun_image_every_n),
        ]
        if variant:
            cmd.append("--" + variant.replace("_", "-"))
        if args.checkpoint:
            cmd += ["--checkpoint", args.checkpoint]
        proc = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=1800)
        if proc.returncode != 0:
            print(proc.stderr[-3000:], file=sys.stderr)
            raise SystemExit(f"case {case} failed")
        r = json.loads(proc.stdout.strip().splitlines()[-1])
        rows.append(
            {
                "detector": {
                    "onnx": f"{Path(model).name if model else 'shipped model'}, onnxruntime",
                    "light_torch": "shipped model, torch eager",
                    "r50": "torchvision R50-FPN 1200x800, torch eager",
                }[case],
                "rerun": rerun,
                "camera_fps": camera_fps,
                "sim_render": "every grab" if variant == "eager_sim" else "frames taken",
                "mmap_threshold": "glibc dynamic" if variant == "glibc_mmap" else "fixed 128 KiB",
                "frame_taken": "newest always" if variant == "newest_always" else "fresh (0.5 period)",
                "repeat": repeat,
                **r,
            }
        )
    base = rows[0]
    for r in rows:
        r["latency_vs_shipped"] = round(r["latency_ms_p50"] / max(base["latency_ms_p50"], 1e-9), 2)
        r["fps_vs_shipped"] = round(r["fps"] / max(base["fps"], 1e-9), 3)
    flat = [{k: v for k, v in r.items() if k != "stage_ms_p50"} for r in rows]
    medians = _medians_over_repeats(flat) if args.repeats > 1 else []
    report(
        "edge",
        flat,
        {
            "stage_ms_p50": [r["stage_ms_p50"] for r in rows],
            "median_over_repeats": medians,
            "targets": {"fps": 10, "latency_ms_p50": 100, "rss_mb": 500},
        },
    )
    if medians:
        print("\nmedian over the repeats:")
        for m in medians:
            print("  " + ", ".join(f"{k} {v}" for k, v in m.items()))
    for r in rows:
        print(
            f"{r['detector']} / rerun {r['rerun']} / camera {r['camera_fps']} fps / {r['sim_render']} / "
            f"mmap {r['mmap_threshold']} / {r['frame_taken']} / repeat {r['repeat']}: "
            f"stages p50 ms {r['stage_ms_p50']}"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
