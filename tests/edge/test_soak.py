"""A bounded soak in CI (issue 8): the daemon laps the demo field (``sim.laps = 0``) with the
default rotating Rerun recording and the journal, for a thousand frames; resident memory after
the warm-up stays flat and the loop keeps sending. ``benchmarks/bench_soak.py`` is the long,
real-time form with latency figures (``--minutes``)."""

from __future__ import annotations

from pathlib import Path

from edge.config import load_config
from edge.daemon import Daemon
from edge.memory import fix_mmap_threshold, resident_mb, thread_count

FRAMES = 1000
WARM_UP_FRAMES = 200
# Measured in session 2 (tiny model, 3000 frames, 16 MB files): +14.8 MB, ~5 kB a frame, inside
# the Rerun SDK (flat with Rerun off); each file was then a new SDK stream, which leaked (see
# edge/recording/writer.py). 25 MB over 800 frames (31 kB a frame) catches a leak of any frame-sized or
# per-detection buffer.
MAX_GROWTH_MB = 25.0


def test_memory_stays_flat_over_a_bounded_soak(edge_model: Path, tmp_path: Path) -> None:
    fix_mmap_threshold()  # as `nutsedge run` does
    cfg = load_config(
        None,
        [
            f'model.path="{edge_model}"',
            "sim.laps=0",
            "sim.realtime=false",
            "run.log_json=false",
            "targets.min_confidence=0.0",  # the random model's every detection becomes a target
            "rerun.rotate_mb=8",  # several files, each on a new file sink, within the soak
        ],
    )
    d = Daemon(config=cfg, run_dir=tmp_path / "run")
    samples: list[tuple[int, float]] = []
    threads: list[int] = []
    try:
        d.start()
        while d.stats.frames < FRAMES:
            assert d.step(), d.stats.summary()
            if d.stats.frames % 100 == 0 and (not samples or samples[-1][0] != d.stats.frames):
                samples.append((d.stats.frames, resident_mb()))
                threads.append(thread_count())
        assert d.parts.grabber is not None
        laps = getattr(d.parts.grabber.source, "lap", 0)
    finally:
        summary = d.close()
    assert laps >= 3, f"the soak should lap the strip several times, got {laps}"
    assert summary["targets_sent"] > 100, summary
    assert len(summary["recording"]) >= 2, "the rotating recording should have rotated"
    # Each rotation once left an SDK stream behind with its threads (edge/recording/writer.py).
    assert max(threads) <= threads[0] + 2, f"threads grew with the rotations: {threads}"
    after_warm_up = [mb for frames, mb in samples if frames >= WARM_UP_FRAMES]
    growth = after_warm_up[-1] - after_warm_up[0]
    assert growth < MAX_GROWTH_MB, (
        f"RSS grew {growth:.1f} MB over {FRAMES - WARM_UP_FRAMES} frames: {samples}"
    )
