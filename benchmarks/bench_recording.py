"""Cost of the Rerun recording and of the target journal per frame (issue 7).

    .venv/bin/python benchmarks/bench_recording.py [--frames 40]

1. Recording, a 1200×800 frame with 10 detections (boxes, P_o outlines, skeletons, centres,
   targets, 4 latency stages): ``--rerun off`` / ``save`` with JPEG q75 at scale 0.5 and 1.0 /
   ``save`` raw at scale 0.5. Two numbers: what the daemon's thread pays per ``log_frame``
   (enqueue only), and the worker's cost per frame (N frames logged and flushed to the file,
   divided by N: JPEG encoding + the SDK), plus the bytes a frame adds to the ``.rrd``.
2. Target journal, 10 targets a frame: fsync per line, one fsync per frame (group commit,
   what the daemon does), no fsync. On the disk that holds the system temp folder.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _report import report

from edge.journal import JournalEntry, TargetJournal
from edge.recording import Detections, LoopStatus, Recorder, TargetMarks

W, H, N_DET = 1200, 800, 10


def turf_like_frame(rng: np.random.Generator) -> np.ndarray:
    """A green textured frame (blurred noise), closer to turf than white noise for JPEG sizes."""
    noise = rng.normal(0, 1, (H, W)).astype(np.float32)
    fine = cv2.GaussianBlur(noise, (0, 0), 1.2)
    coarse = cv2.GaussianBlur(noise, (0, 0), 12.0) * 8
    g = np.clip(110 + 40 * fine + 60 * coarse, 0, 255)
    return np.stack([g * 0.55, g, g * 0.35], axis=2).astype(np.uint8)


def frame_data(rng: np.random.Generator) -> dict[str, Any]:
    xy = rng.uniform([0, 0], [W - 200, H - 200], (N_DET, 2))
    boxes = np.column_stack([xy, xy + rng.uniform(80, 200, (N_DET, 2))])
    masks = []
    for b in boxes:
        w, h = int(b[2] - b[0]), int(b[3] - b[1])
        prob = np.zeros((h, w), np.float32)
        cv2.ellipse(prob, (w // 2, h // 2), (w // 3, h // 6), 30.0, 0, 360, 0.01, -1)
        masks.append((prob, (int(b[0]), int(b[1]))))
    centres = (boxes[:, :2] + boxes[:, 2:]) / 2
    skeletons = [np.column_stack([np.tile(c, (4, 1)), c + rng.uniform(-60, 60, (4, 2))]) for c in centres]
    return {
        "detections": Detections(
            boxes_xyxy_px=boxes,
            scores=rng.uniform(0.3, 1.0, N_DET),
            masks=masks,
            skeletons_px=skeletons,
            centres_px=centres,
        ),
        "targets": TargetMarks(
            targets_cart_m=rng.uniform(-0.3, 0.3, (N_DET, 2)),
            target_ids=np.arange(N_DET),
            target_radius_m=0.03,
        ),
        "status": LoopStatus(
            latency_ms={"capture": 3.0, "infer": 100.0, "decode": 15.0, "send": 0.4},
            fps=5.0,
            drops={"stale": 0, "low_score": 2},
            link_state="up",
        ),
    }


def bench_recording(frames: int, rng: np.random.Generator, tmp: Path) -> list[dict[str, Any]]:
    images = [turf_like_frame(rng) for _ in range(4)]
    data = frame_data(rng)
    cases = [
        ("off", "off", 75, 0.5),
        ("save jpeg q75 scale 0.5", "save", 75, 0.5),
        ("save jpeg q75 scale 1.0", "save", 75, 1.0),
        ("save raw scale 0.5", "save", None, 0.5),
        ("save raw scale 1.0", "save", None, 1.0),
    ]
    rows: list[dict[str, Any]] = []
    for name, mode, quality, scale in cases:
        path = tmp / f"{name.replace(' ', '_')}.rrd"
        spec = "off" if mode == "off" else f"save:{path}"
        recorder = Recorder(
            spec=spec, rotate_mb=None, jpeg_quality=quality, image_scale=scale, queue_frames=frames + 1
        )
        recorder.flush(timeout_s=30)  # the worker is up, the file open
        caller_s = []
        t0 = time.perf_counter()
        for i in range(frames):
            t = time.perf_counter()
            recorder.log_frame(frame_index=i, capture_wall_ns=time.time_ns(), image_rgb=images[i % 4], **data)
            caller_s.append(time.perf_counter() - t)
        recorder.flush(timeout_s=120)
        total_s = time.perf_counter() - t0
        recorder.close(timeout_s=30)
        status = recorder.status()
        size = path.stat().st_size if path.exists() else 0
        rows.append(
            {
                "case": name,
                "caller_us_mean": statistics.mean(caller_s) * 1e6,
                "caller_us_max": max(caller_s) * 1e6,
                "worker_ms_per_frame": total_s / frames * 1e3 if mode != "off" else 0.0,
                "kB_per_frame": size / frames / 1e3,
                "frames_logged": status.frames_logged,
                "dropped": sum(status.frames_dropped.values()),
            }
        )
    return rows


def bench_journal(frames: int, tmp: Path) -> list[dict[str, Any]]:
    def entries(f: int) -> list[JournalEntry]:
        return [
            JournalEntry(
                event="sent",
                target_id=f * N_DET + k,
                x_cart_m=0.3,
                y_cart_m=-0.1,
                radius_m=0.03,
                confidence=0.9,
                frame_index=f,
                capture_time_usec=f * 200_000,
            )
            for k in range(N_DET)
        ]

    rows: list[dict[str, Any]] = []
    for name, fsync, grouped in (
        ("fsync per line", True, False),
        ("fsync per frame (group commit)", True, True),
        ("no fsync", False, True),
    ):
        with TargetJournal(tmp / f"journal-{len(rows)}.jsonl", fsync=fsync) as journal:
            per_frame = []
            for f in range(frames):
                batch = entries(f)
                t = time.perf_counter()
                if grouped:
                    journal.record(batch)
                else:
                    for e in batch:
                        journal.record([e])
                per_frame.append(time.perf_counter() - t)
        rows.append(
            {
                "case": f"journal: {name}",
                "ms_per_frame_10_targets_median": statistics.median(per_frame) * 1e3,
                "ms_per_frame_p95": sorted(per_frame)[int(0.95 * (len(per_frame) - 1))] * 1e3,
                "ms_per_frame_max": max(per_frame) * 1e3,
            }
        )
    return rows


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=40)
    args = ap.parse_args()
    cv2.setNumThreads(1)
    rng = np.random.default_rng(0)
    with tempfile.TemporaryDirectory(prefix="bench-recording-") as d:
        tmp = Path(d)
        rec_rows = bench_recording(args.frames, rng, tmp)
        journal_rows = bench_journal(max(args.frames, 200), tmp)
    report(
        "recording", rec_rows + journal_rows, {"frame_wh": [W, H], "detections": N_DET, "frames": args.frames}
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
