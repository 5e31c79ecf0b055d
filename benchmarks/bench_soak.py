"""Bounded soak of the on-cart daemon: memory and latency must stay flat.

    .venv/bin/python benchmarks/bench_soak.py [--minutes 2] [--sample-s 5] [--rerun default|off]
        [--model edge/models/nutsedge_edge.onnx] [--sim-inbox 1000]

Runs ``edge.daemon.Daemon`` in this process (so RSS is the daemon's) for ``--minutes`` over the
demo field in real time (the default 30 fps camera), driving the strip again whenever it ends (``sim.laps = 0``),
with the simulated autopilot on loopback, the journal and (by default) the rotating Rerun
recording. Every ``--sample-s`` it samples RSS and the capture-to-target latency of the frames
of that window; at the end it fits a line through the windows after the first (warm-up) and
reports the slopes (MB/min, ms/min) with p50/p95 per window, and the recording files' RSS
peaks and troughs against time and against frames processed (MB per 1000 frames: comparable when
a shared machine slows the loop below the camera's rate). Writes benchmarks/results/soak.json at
the end and benchmarks/results/soak.partial.json every minute on the way.

The simulated autopilot is harness, not the daemon: it keeps the newest messages it received
(``edge.mavlink.sim_autopilot.KEEP_RECEIVED``, 20 000, ~8 MB, which take the daemon hours to fill).
``--sim-inbox`` caps it lower for the soak so that its filling is not read as the daemon's growth;
each row says how many messages it has received (``sim_received``).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _report import RESULTS, report


def slope_per_min(t_s: list[float], y: list[float]) -> float:
    """Least-squares slope of y against time, per minute (0 with fewer than 2 points)."""
    if len(t_s) < 2:
        return 0.0
    return float(np.polyfit(np.asarray(t_s) / 60.0, np.asarray(y), 1)[0])


def slope_per_kframe(frames: list[int], y: list[float]) -> float:
    """Least-squares slope of y against frames processed, per 1000 frames (0 with < 2 points)."""
    if len(frames) < 2 or len(set(frames)) < 2:
        return 0.0
    return float(np.polyfit(np.asarray(frames) / 1000.0, np.asarray(y), 1)[0])


def _slopes(name: str, picked: list[dict[str, Any]], suffix: str = "") -> dict[str, float]:
    """``picked`` samples' RSS slope per minute and per 1000 frames, keyed by ``name``."""
    t, mb, n = ([r[k] for r in picked] for k in ("t_s", "rss_mb", "frames_total"))
    return {
        f"rss_{name}_slope_mb_per_min{suffix}": round(slope_per_min(t, mb), 3),
        f"rss_{name}_slope_mb_per_kframe{suffix}": round(slope_per_kframe(n, mb), 4),
    }


def _teeth(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Per recording file (``rec_files`` constant), RSS's highest and lowest sample, and the
    slopes of those over the files that were complete (the last one still growing is left out),
    per minute and per 1000 frames processed; again without the first file, whose trough is the
    start-up (model and SDK still warming) rather than a tooth's floor."""
    by_file: dict[int, list[dict[str, Any]]] = {}
    for r in rows:
        by_file.setdefault(int(r["rec_files"]), []).append(r)
    whole = [rs for _, rs in sorted(by_file.items())][:-1]
    peaks = [max(rs, key=lambda r: r["rss_mb"]) for rs in whole]
    troughs = [min(rs, key=lambda r: r["rss_mb"]) for rs in whole]
    return {
        "rss_peak_per_file_mb": [r["rss_mb"] for r in peaks],
        "rss_trough_per_file_mb": [r["rss_mb"] for r in troughs],
        "rss_trough_per_file_t_s": [r["t_s"] for r in troughs],
        "frames_per_file_end": [rs[-1]["frames_total"] for rs in whole],
        **_slopes("peak", peaks),
        **_slopes("trough", troughs),
        **_slopes("peak", peaks[1:], "_after_first_file"),
        **_slopes("trough", troughs[1:], "_after_first_file"),
    }


def figures_of(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """The slopes and totals of the windows so far (the first, warm-up window left out)."""
    steady = [r for r in rows[1:] if r["lat_p50_ms"] is not None]
    t = [r["t_s"] for r in steady]
    load1 = [r["load1"] for r in rows]
    last = rows[-1] if rows else None
    return {
        "rss_slope_mb_per_min": round(slope_per_min(t, [r["rss_mb"] for r in steady]), 3),
        "rss_slope_mb_per_kframe": round(
            slope_per_kframe([r["frames_total"] for r in steady], [r["rss_mb"] for r in steady]), 4
        ),
        "lat_p50_slope_ms_per_min": round(slope_per_min(t, [r["lat_p50_ms"] for r in steady]), 3),
        "lat_p95_slope_ms_per_min": round(slope_per_min(t, [r["lat_p95_ms"] for r in steady]), 3),
        # The recording's rotation makes RSS a sawtooth (the SDK's per-sink memory goes with
        # each file): its teeth's peaks and troughs, and their slopes, say whether it is bounded.
        **_teeth(steady),
        "rss_first_mb": rows[0]["rss_mb"] if rows else None,
        "rss_last_mb": last["rss_mb"] if last else None,
        "rss_max_mb": max((r["rss_mb"] for r in rows), default=None),
        "frames_processed": last["frames_total"] if last else 0,
        "wall_s": last["t_s"] if last else 0.0,
        "frames_per_wall_s": round(last["frames_total"] / last["t_s"], 2) if last and last["t_s"] else 0.0,
        "load1_min_mean_max": (
            [round(min(load1), 2), round(float(np.mean(load1)), 2), round(max(load1), 2)] if load1 else None
        ),
    }


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--minutes", type=float, default=2.0)
    p.add_argument("--sample-s", type=float, default=5.0)
    p.add_argument("--rerun", default="default", help="rerun.spec for the run (default: rotating .rrd)")
    p.add_argument("--model", default="", help="ONNX model (default: the shipped edge model)")
    p.add_argument(
        "--sim-inbox", type=int, default=1000, help="messages the simulated autopilot keeps (harness)"
    )
    p.add_argument(
        "--from-json", default="", help="only recompute the figures of a soak(.partial).json's rows"
    )
    a = p.parse_args(argv)
    if a.from_json:
        for k, v in figures_of(json.loads(Path(a.from_json).read_text())["rows"]).items():
            print(f"{k}: {v}")
        return 0

    from edge.config import load_config
    from edge.daemon import Daemon
    from edge.mavlink import sim_autopilot
    from edge.memory import fix_mmap_threshold, resident_mb

    fix_mmap_threshold()  # as `nutsedge run` does
    sim_autopilot.KEEP_RECEIVED = a.sim_inbox  # read when the daemon builds the simulator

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
    partial = RESULTS / "soak.partial.json"
    RESULTS.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="soak-") as tmp:
        d = Daemon(config=cfg, run_dir=Path(tmp) / "run")
        t0 = time.monotonic()
        end = t0 + a.minutes * 60.0
        next_sample = t0 + a.sample_s
        next_partial = t0 + 60.0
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
                rec = d.parts.recorder.status() if d.parts.recorder is not None else None
                rows.append(
                    {
                        "t_s": round(now - t0, 1),
                        "rss_mb": round(resident_mb(), 1),
                        "frames": frames,
                        "frames_total": d.stats.frames,
                        "fps": round(frames / a.sample_s, 2),
                        "lat_p50_ms": round(float(np.percentile(lat, 50)), 1) if lat.size else None,
                        "lat_p95_ms": round(float(np.percentile(lat, 95)), 1) if lat.size else None,
                        "sent": d.stats.sent,
                        "plants": d.stats.plants,
                        "laps": getattr(d.parts.grabber.source, "lap", None) if d.parts.grabber else None,
                        "rec_dropped": sum(rec.frames_dropped.values()) if rec else 0,
                        "rec_files": len(rec.files) if rec else 0,
                        "sim_received": getattr(
                            getattr(d.parts.rig, "autopilot", None), "_received_total", None
                        ),
                        "load1": round(os.getloadavg()[0], 2),
                    }
                )
                print(rows[-1], flush=True)
                if now >= next_partial:
                    next_partial = now + 60.0
                    _write_partial(partial, rows, a)
        finally:
            summary = d.close()
    load_after = os.getloadavg()
    figures = {
        "minutes": a.minutes,
        "sample_s": a.sample_s,
        "rerun": a.rerun,
        "sim_inbox": a.sim_inbox,
        **figures_of(rows),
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
    partial.unlink(missing_ok=True)
    for k, v in figures.items():
        print(f"{k}: {v}")
    return 0


def _write_partial(path: Path, rows: list[dict[str, Any]], a: argparse.Namespace) -> None:
    """The figures so far, for a soak that is stopped or still running (replaced atomically)."""
    doc = {"benchmark": "soak", "partial": True, "args": vars(a), "figures": figures_of(rows), "rows": rows}
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(doc, indent=1))
    os.replace(tmp, path)


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
