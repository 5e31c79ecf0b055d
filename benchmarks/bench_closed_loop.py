"""Closed loop on this machine: the daemon over the demo field (realtime, the daemon's default
30 fps camera at 1200x800; ``--set camera.fps=10`` for another) -> MAVLink -> the scoring
sprayer, scored against the field's ground truth.

    .venv/bin/python benchmarks/bench_closed_loop.py [--speeds 0.5,1,2]
        [--detectors shipped,green,oracle] [--start-x-m 1.0] [--length-m 3.0]
        [--r50-length-m 1.0] [--model edge/models/nutsedge_edge.onnx]
        [--field data/field-hard/field.json ...] [--repeats 2]

``--field`` (repeatable) drives other fields than the bundled demo field (``camera.source =
"sim:FIELD"``), ``--length-m 0`` each to its strip's end, ``--repeats N`` every case N times
(real time: repeats differ). With repeats the table ends with one row per field pooled over its
repeats (position error p50 / p95 over every matched target of them: the issue's goals are per
field over at least 100 plants, and a p95 over one 24-plant strip is one plant's error), then
each detector's sums over every field per speed; the JSON's ``met_shipped_per_field`` checks
the goals (GOALS_1MPS, GOALS_2MPS_HIT_RATE_MIN) on the pooled rows.

Detectors: ``shipped`` (the ONNX model, onnxruntime), ``green`` (the green-pixel threshold
baseline, edge.sim.green), ``oracle`` (the field's true skeletons through the decoder: the cost
of geometry, timing and the decoder alone), ``r50`` (torchvision Mask R-CNN R50-FPN, 1200x800,
eager, *random weights*: its latency and fps are real, its hit rate is meaningless; run only at
0.5 m/s over ``--r50-length-m``). Each case runs in its own process; the cart drives
``--length-m`` from ``--start-x-m`` (the strip length is the option that bounds the run time).
Writes benchmarks/results/closed_loop.json and a strip picture per case into
benchmarks/results/closed_loop/.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, cast

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _report import RESULTS, report

REPO = Path(__file__).resolve().parents[1]
GOALS_1MPS = {
    "hit_rate_min": 0.99,
    "herbicide_pct_max": 10.0,
    "pos_err_cm_p95_max": 2.0,
    "false_sprays_per_10_max": 1.0,
    "targets_per_plant_max": 1.1,
}
"""Issue 16's closed-loop goals at 1 m/s (per field, over at least 100 plants)."""
GOALS_2MPS_HIT_RATE_MIN = 0.95


def run_case(
    detector: str,
    speed_mps: float,
    *,
    start_x_m: float,
    length_m: float,
    model: str,
    sets: list[str],
    name: str,
    field: str = "",
) -> dict[str, Any]:
    from edge.config import load_config
    from edge.daemon import Daemon
    from edge.field import DEFAULT_FIELD, load_field
    from edge.inference import InferenceEngine
    from edge.parts import build_camera
    from edge.sim.drive import drive_strip
    from edge.sim.green import GreenParams, GreenThresholdDetector
    from edge.sim.motion import CartMotion, SpeedProfile
    from edge.sim.oracle import OracleDetector
    from edge.sim.rig import SimRig
    from edge.sim.score import write_score

    base = ["sim.realtime=true", 'rerun.spec="off"', "run.log_json=true"]
    if model:
        base.append(f"model.path={json.dumps(model)}")
    if field:
        base.append(f"camera.source={json.dumps('sim:' + field)}")
    cfg = load_config(None, [*base, *sets])
    field_map = load_field(Path(field) if field else DEFAULT_FIELD)
    motion = CartMotion(profile=SpeedProfile.constant(speed_mps), start_x_m=start_x_m)
    camera = build_camera(cfg)
    engine: Any = None
    if detector == "green":
        engine = GreenThresholdDetector(params=GreenParams(m_per_px=camera.m_per_px_at_centre()))
    elif detector == "oracle":
        engine = OracleDetector(field_map=field_map, camera=camera, motion=motion)
    elif detector == "r50":
        from bench_edge import torch_detector

        engine = torch_detector("r50", None)
    if length_m <= 0:  # to the strip's end: the camera stops once its footprint reaches it
        ahead_m = float(np.nanmax(camera.footprint_cart_m()[:, 0]))
        length_m = field_map.length_m - ahead_m - start_x_m - 0.05
    end_x_m = start_x_m + length_m
    rig = SimRig(cfg=cfg, realtime=cfg.sim.realtime, motion=motion)
    # The daemon's journal and logs are not kept (a failing thread's late write must not lose the case).
    with tempfile.TemporaryDirectory(prefix="closed-loop-", ignore_cleanup_errors=True) as run_tmp:
        daemon = Daemon(config=cfg, run_dir=Path(run_tmp), engine=cast(InferenceEngine, engine), rig=rig)
        run = drive_strip(daemon, rig, start_x_m=start_x_m, end_x_m=end_x_m)
    # Its paths name the removed folder.
    summary = {k: v for k, v in run.summary.items() if k not in ("run_dir", "journal", "recording")}
    score, sprays, sprayer, region = run.score, run.sprays, run.sprayer, run.region
    paths = write_score(
        RESULTS / name,
        score=score,
        sprays=sprays,
        targets=sprayer.targets(),
        field_map=field_map,
        extra={"detector": detector, "speed_mps": speed_mps, "summary": summary, "overrides": sets},
        name=f"{detector}_{speed_mps:g}mps" + (f"_{field_map.path.parent.name}" if field else ""),
    )
    h = score.headline()
    return {
        "detector": detector,
        "speed_mps": speed_mps,
        "field": field_map.path.parent.name,
        "camera_fps": cfg.camera.fps,
        "strip_m": round(region.length_m, 2),
        "frames": summary["frames"],
        "fps": round(summary["frames"] / run.drive_s, 2),
        "plants": h["plants"],
        "hit": h["hit"],
        "hit_rate": h["hit_rate"],
        "false_sprays": h["false_sprays"],
        "herbicide_pct": h["herbicide_pct"],
        "pos_err_cm_p50": h["pos_err_cm_p50"],
        "pos_err_cm_p95": h["pos_err_cm_p95"],
        "targets": h["targets"],
        "false_targets": h["false_targets"],
        "off_strip_targets": score.off_strip_targets,
        "late_targets": h["late_targets"],
        "capture_to_spray_ms_p50": h["capture_to_spray_ms_p50"],
        "capture_to_receipt_ms_p50": h["capture_to_receipt_ms_p50"],
        "capture_to_targets_ms_p50": summary["latency_ms_p50"],
        "stop_reason": summary["stop_reason"],  # "strip length", or the strip was not all seen
        "dropped": summary["targets_dropped"],
        "picture": str(paths["png"].relative_to(REPO)),
        "pos_errors_cm": [round(100.0 * e, 3) for e in score.position_errors_m],
    }


def _sums(rows: list[dict[str, Any]], label: Callable[[dict[str, Any]], str | None]) -> list[dict[str, Any]]:
    """One row per (detector, speed, ``label(row)``; rows labelled None are left out): counts
    summed over the label's runs, rates of those sums, the strip-weighted herbicide share and
    the position error pooled over every matched target of them (a p95 over one 24-plant strip
    is one plant's error)."""
    out: dict[tuple[Any, ...], dict[str, Any]] = {}
    errors: dict[tuple[Any, ...], list[float]] = {}
    weighted: dict[tuple[Any, ...], list[float]] = {}
    distinct: dict[tuple[Any, ...], dict[str, int]] = {}
    for r in rows:
        name = label(r)
        if name is None:
            continue
        key = (r["detector"], r["speed_mps"], name)
        s = out.setdefault(
            key,
            {
                "detector": r["detector"],
                "speed_mps": r["speed_mps"],
                "field": name,
                "runs": 0,
                "plants": 0,
                "hit": 0,
                "false_sprays": 0,
                "targets": 0,
                "false_targets": 0,
                "off_strip_targets": 0,
            },
        )
        s["runs"] += 1
        for k in ("plants", "hit", "false_sprays", "targets", "false_targets", "off_strip_targets"):
            s[k] += r.get(k) or 0
        distinct.setdefault(key, {})[r.get("field", "")] = r["plants"] or 0
        errors.setdefault(key, []).extend(r.get("pos_errors_cm") or [])
        if r.get("herbicide_pct") is not None and r.get("strip_m"):
            w = weighted.setdefault(key, [0.0, 0.0])
            w[0] += r["herbicide_pct"] * r["strip_m"]
            w[1] += r["strip_m"]
    for key, s in out.items():
        s["hit_rate"] = round(s["hit"] / s["plants"], 4) if s["plants"] else None
        # Targets past a strip's side aim where there is no ground truth (edge/sim/score.py).
        on_plants = s["targets"] - s["off_strip_targets"]
        s["targets_per_plant_hit"] = round(on_plants / s["hit"], 3) if s["hit"] else None
        s["plants_distinct"] = sum(distinct[key].values())
        s["false_sprays_per_10_plants"] = (
            round(10 * s["false_sprays"] / s["plants"], 2) if s["plants"] else None
        )
        area = weighted.get(key)
        s["herbicide_pct"] = round(area[0] / area[1], 2) if area and area[1] else None
        e = errors.get(key, [])
        s["pos_err_n"] = len(e)
        s["pos_err_cm_p50"] = round(float(np.percentile(e, 50)), 2) if e else None
        s["pos_err_cm_p95"] = round(float(np.percentile(e, 95)), 2) if e else None
    return list(out.values())


def sums_per_detector(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """One row per (detector, speed) over every field and repeat (:func:`_sums`)."""
    return _sums(rows, lambda r: "all (sum)")


def sums_per_field(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """One row per (detector, speed, field) over its repeats (:func:`_sums`)."""
    return _sums(rows, lambda r: f"{r.get('field', '')} (pooled)")


def sums_per_group(rows: list[dict[str, Any]], groups: dict[str, list[str]]) -> list[dict[str, Any]]:
    """One row per (detector, speed, group) over the group's fields (folder names) and repeats:
    fields of one kind pooled to the 100 distinct plants the goals ask for (:func:`_sums`)."""
    group_of = {f: g for g, fields in groups.items() for f in fields}
    return _sums(rows, lambda r: f"{group_of[r['field']]} (group)" if r.get("field") in group_of else None)


def parse_groups(specs: list[str]) -> dict[str, list[str]]:
    """``--group NAME=FIELD,FIELD`` (field folder names) -> {NAME: [FIELD, ...]}."""
    groups: dict[str, list[str]] = {}
    for spec in specs:
        name, sep, fields = spec.partition("=")
        if not sep or not name or not fields:
            raise SystemExit(f"--group {spec!r}: give NAME=FIELD,FIELD (field folder names, e.g. demo_field)")
        groups[name] = [f for f in fields.split(",") if f]
    return groups


def goals_met(pooled: list[dict[str, Any]], detector: str = "shipped") -> dict[str, dict[str, bool]]:
    """Issue 16's closed-loop goals per field, on the rows pooled over repeats: at 1 m/s hit
    rate, p95 position error, false sprays per 10 plants, herbicide share and targets per plant
    hit; at 2 m/s the hit rate; and whether the field has the 100 distinct plants the issue asks
    the goals to be measured over (repeats pass the same plants again)."""
    met: dict[str, dict[str, bool]] = {}
    for r in pooled:
        if r["detector"] != detector:
            continue
        m = met.setdefault(r["field"], {})
        m["at_least_100_plants"] = r["plants_distinct"] >= 100
        if r["speed_mps"] == 1.0:
            m["hit_rate_1mps"] = (r["hit_rate"] or 0) >= GOALS_1MPS["hit_rate_min"]
            p95 = r["pos_err_cm_p95"]
            m["pos_err_cm_p95_1mps"] = p95 is not None and p95 <= GOALS_1MPS["pos_err_cm_p95_max"]
            f10 = r["false_sprays_per_10_plants"]
            m["false_sprays_per_10_1mps"] = f10 is not None and f10 <= GOALS_1MPS["false_sprays_per_10_max"]
            hp = r["herbicide_pct"]
            m["herbicide_pct_1mps"] = hp is not None and hp <= GOALS_1MPS["herbicide_pct_max"]
            tpp = r["targets_per_plant_hit"]
            m["targets_per_plant_1mps"] = tpp is not None and tpp <= GOALS_1MPS["targets_per_plant_max"]
        elif r["speed_mps"] == 2.0:
            m["hit_rate_2mps"] = (r["hit_rate"] or 0) >= GOALS_2MPS_HIT_RATE_MIN
    return met


def _model_info(model: str) -> dict[str, Any]:
    import hashlib

    from edge.inference import SHIPPED_MODEL

    path = Path(model) if model else SHIPPED_MODEL
    data = path.read_bytes()
    return {
        "path": str(path),
        "sha256_12": hashlib.sha256(data).hexdigest()[:12],
        "mtime": time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(path.stat().st_mtime)),
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--speeds", default="0.5,1,2")
    ap.add_argument("--detectors", default="shipped,green,oracle", help="any of shipped,green,oracle,r50")
    ap.add_argument("--start-x-m", type=float, default=1.0)
    ap.add_argument("--length-m", type=float, default=3.0, help="strip length driven per case")
    ap.add_argument("--r50-length-m", type=float, default=1.0)
    ap.add_argument("--model", default="")
    ap.add_argument(
        "--set", action="append", default=[], metavar="SECTION.KEY=VALUE", help="daemon config override"
    )
    ap.add_argument(
        "--field",
        action="append",
        default=[],
        help="field.json to drive (repeatable; default the demo field)",
    )
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument(
        "--group",
        action="append",
        default=[],
        metavar="NAME=FIELD,FIELD",
        help="pool these fields (folder names) into one row per detector and speed; repeatable",
    )
    ap.add_argument("--name", default="closed_loop", help="results: benchmarks/results/NAME.json and NAME/")
    ap.add_argument("--case", help=argparse.SUPPRESS)
    args = ap.parse_args()
    groups = parse_groups(args.group)
    if args.case:
        detector, speed = args.case.split(":")
        row = run_case(
            detector,
            float(speed),
            start_x_m=args.start_x_m,
            length_m=args.length_m,
            model=args.model,
            sets=args.set,
            name=args.name,
            field=args.field[0] if args.field else "",
        )
        print(json.dumps(row))
        return 0
    speeds = [float(s) for s in args.speeds.split(",")]
    cases = []
    for _repeat in range(args.repeats):
        for fld in args.field or [""]:
            for det in args.detectors.split(","):
                if det == "r50":
                    cases.append((det, 0.5, args.r50_length_m, fld))
                else:
                    cases += [(det, s, args.length_m, fld) for s in speeds]
    rows = []
    load_start = os.getloadavg()
    t0 = time.monotonic()
    for det, speed, length, fld in cases:
        cmd = [
            sys.executable,
            __file__,
            "--case",
            f"{det}:{speed}",
            "--start-x-m",
            str(args.start_x_m),
            "--length-m",
            str(length),
            "--model",
            args.model,
            "--name",
            args.name,
            *(["--field", fld] if fld else []),
        ]
        for o in args.set:
            cmd += ["--set", o]
        proc = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=900)
        if proc.returncode != 0:
            print(proc.stderr[-3000:], file=sys.stderr)
            raise SystemExit(f"case {det} at {speed} m/s failed")
        rows.append(json.loads(proc.stdout.strip().splitlines()[-1]))
        print(f"  {det} {speed} m/s {fld} done ({time.monotonic() - t0:.0f} s)", file=sys.stderr)
    flat = [{k: v for k, v in r.items() if k not in ("dropped", "picture", "pos_errors_cm")} for r in rows]
    pooled = sums_per_field(rows)
    grouped = sums_per_group(rows, groups)
    if args.repeats > 1:
        flat += pooled
    flat += grouped
    if len(args.field) > 1 or args.repeats > 1:
        flat += sums_per_detector(rows)
    goals: dict[str, Any] = {
        "targets_shipped_1mps": GOALS_1MPS,
        "target_shipped_2mps_hit_rate": GOALS_2MPS_HIT_RATE_MIN,
        "met_shipped_per_field": goals_met(pooled + grouped),
    }
    report(
        args.name,
        flat,
        {
            **goals,
            "details": rows,
            "notes": "r50: random weights (latency and fps only; its hit rate is meaningless). "
            "oracle: true skeletons through the decoder (geometry, timing and decoder cost).",
            "command": " ".join(sys.argv),
            "model": _model_info(args.model),
            "overrides": args.set,
            "load_average_at_start": load_start,
            "load_average_at_end": os.getloadavg(),
        },
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
