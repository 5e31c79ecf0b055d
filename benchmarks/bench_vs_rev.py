"""The whole edge loop of this working tree beside the same loop at an older git revision, in one
run: does a change to the code (not the model) slow the cart down?

    .venv/bin/python benchmarks/bench_vs_rev.py [--rev HEAD] [--repeats 3] [--frames 60]

Checks REV out into a temporary git worktree and runs ``benchmarks/bench_edge.py`` of each tree
in turn (old, new, old, new, ...: a noisy machine slows both alike), each with the same model
file (``--model``, default the working tree's shipped model), the 30 fps camera, Rerun off and
on, no R50 case. Reports fps, capture-to-target latency and peak memory per tree (medians over
the repeats) and the ratios new / old. Writes benchmarks/results/vs_rev.json.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

from _report import report

ROOT = Path(__file__).resolve().parent.parent
METRICS = ("fps", "latency_ms_p50", "latency_ms_p95", "peak_rss_mb", "targets_sent")


def run_tree(tree: Path, *, model: Path, frames: int) -> list[dict[str, Any]]:
    """One ``bench_edge.py`` run of ``tree`` (its own code on PYTHONPATH); its ONNX rows."""
    out = tree / "benchmarks" / "results" / "edge.json"
    out.unlink(missing_ok=True)
    env = {**os.environ, "PYTHONPATH": str(tree)}
    cmd = [
        sys.executable,
        str(tree / "benchmarks" / "bench_edge.py"),
        "--frames",
        str(frames),
        "--r50-frames",
        "0",
        "--camera-fps",
        "30",
        "--model",
        str(model),
    ]
    subprocess.run(cmd, cwd=tree, env=env, check=True, stdout=subprocess.DEVNULL)
    rows = json.loads(out.read_text())["rows"]
    return [r for r in rows if "onnxruntime" in r["detector"] and r.get("sim_render") == "frames taken"]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument(
        "--rev",
        default="HEAD",
        help="the older revision (a commit, tag or branch; default HEAD: the uncommitted change)",
    )
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--model", type=Path, default=ROOT / "edge" / "models" / "nutsedge_edge.onnx")
    a = ap.parse_args(argv)
    model = a.model.resolve()
    rev = subprocess.run(
        ["git", "rev-parse", "--short", a.rev], cwd=ROOT, check=True, capture_output=True, text=True
    ).stdout.strip()
    runs: dict[str, list[dict[str, Any]]] = {"old": [], "new": []}
    with tempfile.TemporaryDirectory(prefix="nutsedge-rev-") as tmp:
        old_tree = Path(tmp) / "old"
        subprocess.run(
            ["git", "worktree", "add", "--detach", str(old_tree), rev],
            cwd=ROOT,
            check=True,
            capture_output=True,
        )
        try:
            for k in range(a.repeats):
                for side, tree in (("old", old_tree), ("new", ROOT)):
                    for row in run_tree(tree, model=model, frames=a.frames):
                        runs[side].append({**row, "repeat": k})
                    print(f"repeat {k + 1}/{a.repeats}: {side} done", file=sys.stderr)
        finally:
            subprocess.run(["git", "worktree", "remove", "--force", str(old_tree)], cwd=ROOT, check=False)
    table: list[dict[str, Any]] = []
    for rerun in sorted({r["rerun"] for r in runs["new"]}):
        med = {
            side: {m: statistics.median(r[m] for r in runs[side] if r["rerun"] == rerun) for m in METRICS}
            for side in ("old", "new")
        }
        for side in ("old", "new"):
            table.append(
                {
                    "code": f"{side} ({rev if side == 'old' else 'working tree'})",
                    "rerun": rerun,
                    **{m: round(v, 2) for m, v in med[side].items()},
                }
            )
        table.append(
            {
                "code": "new / old",
                "rerun": rerun,
                **{m: round(med["new"][m] / med["old"][m], 3) if med["old"][m] else None for m in METRICS},
            }
        )
    report(
        "vs_rev",
        table,
        extra={"rev": rev, "model": str(model), "repeats": a.repeats, "frames": a.frames, "runs": runs},
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
