"""Bounded soak of the on-cart daemon: memory and latency must stay flat.

    .venv/bin/python benchmarks/bench_soak.py [--minutes 2] [--sample-s 5] [--rerun default|off]
        [--model edge/models/nutsedge_edge.onnx]

Runs ``edge.daemon.Daemon`` in this process (so RSS is the daemon's) for ``--minutes`` over the
demo field in real time (the default 30 fps camera), driving the strip again whenever it ends (``sim.laps = 0``),
with the simulated autopilot on loopback, the journal and (by default) the rotating Rerun
recording. Every ``--sample-s`` it samples RSS and the capture-to-target latency of the frames
of that window; at the end it fits a line through the windows after the first (warm-up) and
reports the slopes (MB/min, ms/min) with p50/p95 per window. Writes benchmarks/results/soak.json.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _report import report


def slope_per_min(t_s: list[float], y: list[float]) -> float:
    """Least-squares slope of y against time, per minute (0 with fewer than 2 points)."""
    if len(t_s) < 2:
        return 0.0
    return float(np.polyfit(np.asarray(t_s) / 60.0, np.asarray(y), 1)[0])


def _teeth(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Per recording file (``rec_files`` constant), RSS's highest and lowest sample, and the
    slopes of those over the files that were complete (the last one still growing is left out)."""
    by_file: dict[int, list[dict[str, Any]]] = {}
    for r in rows:
        by_file.setdefault(int(r["rec_files"]), []).append(r)
    whole = [rs for _, rs in sorted(by_file.items())][:-1]
    peaks = [max(rs, key=lambda r: r["rss_mb"]) for rs in whole]
    troughs = [min(rs, key=lambda r: r["rss_mb"]) for rs in whole]
    return {
        "rss_peak_per_file_mb": [r["rss_mb"] for r in peaks],
        "rss_trough_per_file_mb": [r["rss_mb"] for r in troughs],
        "rss_peak_slope_mb_per_min": round(
            slope_per_min([r["t_s"] for r in peaks], [r["rss_mb"] for r in peaks]), 3
        ),
        "rss_trough_slope_mb_per_min": round(
            slope_per_min([r["t_s"] for r in troughs], [r["rss_mb"] for r in troughs]), 3
        ),
    }


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--minutes", type=float, default=2.0)
    p.add_argument("--sample-s", type=float, default=5.0)
    p.add_argument("--rerun", default="default", help="rerun.spec for the run (default: rotating .rrd)")
    p.add_argument("--model", default="", help="ONNX model (default: the shipped edge model)")
    a = p.parse_args(argv)

    from edge.config import load_config
    from edge.daemon import Daemon
    from edge.memory import fix_mmap_threshold, resident_mb

    fix_mmap_threshold()  # as `nutsedge run` does

    # sim.laps = 0: the simulated camera drives the strip again and again on its own clock, on
    # one loaded field (the simulated autopilot then does not score sprays).
    sets = [
        f"rerun.spec={a.rerun!r}".replace("'", '"'),
        "run.log_json=false",
        "model.threads=2",
        "sim.laps=0",
    ]
    if a.model:
        sets.append(f'model.path="{a.model}"')
    cfg = load_config(None, sets)
    rows: list[dict[str, Any]] = []
    load_before = os.getloadavg()
    with tempfile.TemporaryDirectory(prefix="soak-") as tmp:
        d = Daemon(config=cfg, run_dir=Path(tmp) / "run")
        t0 = time.monotonic()
        end = t0 + a.minutes * 60.0
        next_sample = t0 + a.sample_s
        frames_seen = 0
        try:
            d.start()
            while time.monotonic() < end and d.step():
                now = time.monotonic()
                if now < next_sample:
                    continue
                next_sample = now + a.sample_s
                frames = d.stats.frames - frames_seen
                frames_seen = d.stats.frames
                # The daemon keeps the last STATS_WINDOW latencies: this window's are the newest.
                lat = np.asarray(list(d.stats.latency_ms)[-frames:] if frames else [], np.float64)
                rec = d.recorder.status() if d.recorder is not None else None
                rows.append(
                    {
                        "t_s": round(now - t0, 1),
                        "rss_mb": round(resident_mb(), 1),
                        "frames": frames,
                        "fps": round(frames / a.sample_s, 2),
                        "lat_p50_ms": round(float(np.percentile(lat, 50)), 1) if lat.size else None,
                        "lat_p95_ms": round(float(np.percentile(lat, 95)), 1) if lat.size else None,
                        "sent": d.stats.sent,
                        "laps": getattr(d.grabber.source, "lap", None) if d.grabber else None,
                        "rec_dropped": sum(rec.frames_dropped.values()) if rec else 0,
                        "rec_files": len(rec.files) if rec else 0,
                    }
                )
                print(rows[-1], flush=True)
        finally:
            summary = d.close()
    load_after = os.getloadavg()
    steady = [r for r in rows[1:] if r["lat_p50_ms"] is not None]
    t = [r["t_s"] for r in steady]
    figures = {
        "minutes": a.minutes,
        "sample_s": a.sample_s,
        "rerun": a.rerun,
        "rss_slope_mb_per_min": round(slope_per_min(t, [r["rss_mb"] for r in steady]), 3),
        "lat_p50_slope_ms_per_min": round(slope_per_min(t, [r["lat_p50_ms"] for r in steady]), 3),
        "lat_p95_slope_ms_per_min": round(slope_per_min(t, [r["lat_p95_ms"] for r in steady]), 3),
        # The recording's rotation makes RSS a sawtooth (the SDK's per-sink memory goes with
        # each file): its teeth's peaks and troughs, and their slopes, say whether it is bounded.
        **_teeth(steady),
        "rss_first_mb": rows[0]["rss_mb"] if rows else None,
        "rss_last_mb": rows[-1]["rss_mb"] if rows else None,
        "frames": summary["frames"],
        "fps": summary["fps"],
        "targets_sent": summary["targets_sent"],
        "latency_ms_p50": summary["latency_ms_p50"],
        "latency_ms_p95": summary["latency_ms_p95"],
        "stop_reason": summary["stop_reason"],
        "loadavg_1_5_15_before": [round(x, 2) for x in load_before],
        "loadavg_1_5_15_after": [round(x, 2) for x in load_after],
    }
    report("soak", rows, extra={"figures": figures})
    for k, v in figures.items():
        print(f"{k}: {v}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
