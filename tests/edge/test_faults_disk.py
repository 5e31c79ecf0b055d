"""The disk (issue 13): the recording yields the disk to the target journal, and a journal that
can no longer be written stops spraying at once with exit status 5, a whole journal (no torn
line) and no empty summary.json. The disks are small tmpfs mounts (root only: skipped, saying
so, elsewhere)."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest
from _fault_rig import journal, make_daemon, overrides, sent_entries, step_for, step_until

from edge.mavlink.sim_autopilot import SimAutopilot
from edge.parts import EXIT_JOURNAL_FAILED
from edge.run_dir import write_json_atomic

REPO = Path(__file__).resolve().parents[2]
REALTIME = ("sim.realtime=true", "camera.fps=10", "sim.speed_mps=0.5", "sim.laps=0")


def mount_tmpfs(where: Path, size: str) -> Path:
    where.mkdir()
    if shutil.which("mount") is None:
        pytest.skip("no `mount` command to make a small tmpfs")
    made = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(where)], capture_output=True, text=True
    )
    if made.returncode != 0:
        pytest.skip(f"cannot mount a {size} tmpfs here (needs root): {made.stderr.strip()}")
    return where


@pytest.fixture
def small_disk(tmp_path: Path) -> Iterator[Path]:
    """A 4 MiB tmpfs, empty."""
    mount = mount_tmpfs(tmp_path / "small", "4m")
    try:
        yield mount
    finally:
        subprocess.run(["umount", "-l", str(mount)], capture_output=True)


@pytest.fixture
def nearly_full_disk(tmp_path: Path) -> Iterator[Path]:
    """A 1 MiB tmpfs with ~24 kB left: room for a few frames of journal lines."""
    mount = mount_tmpfs(tmp_path / "full", "1m")
    try:
        free = shutil.disk_usage(mount).free
        (mount / "filler").write_bytes(b"\0" * max(free - 24_000, 0))
        yield mount
    finally:
        subprocess.run(["umount", "-l", str(mount)], capture_output=True)


def rrd_verify(path: Path) -> None:
    rerun = Path(sys.executable).parent / "rerun"
    proc = subprocess.run(
        [str(rerun), "rrd", "verify", str(path)], capture_output=True, text=True, timeout=60
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr


def test_the_recording_yields_the_disk_to_the_journal(edge_model: Path, small_disk: Path) -> None:
    """Run folder and recording on a 4 MiB disk with a 2.5 MB floor: the recording pauses with
    a reason before the floor, spraying and the journal go on, the disk keeps its floor.
    (Before: the recording filled the disk in seconds and the journal's write failed.)"""
    run_dir = small_disk / "run"
    d = make_daemon(
        edge_model,
        run_dir,
        *REALTIME,
        "rerun.image_scale=1.0",
        "rerun.jpeg_quality=95",
        "rerun.rotate_mb=0.3",
        "rerun.min_free_mb=2.5",
    )
    try:
        d.start()
        assert d.parts.recorder is not None
        recorder = d.parts.recorder
        assert step_until(d, lambda: recorder.status().paused_reason is not None, timeout_s=30), (
            recorder.status()
        )
        sent_at_pause = d.stats.sent
        step_for(d, 2.0)
        free_after = shutil.disk_usage(small_disk).free
        status = recorder.status()
    finally:
        summary = d.close()
    assert status.paused_reason is not None and "rerun.min_free_mb" in status.paused_reason
    assert status.frames_dropped.get("storage_budget", 0) > 0
    assert d.stats.sent > sent_at_pause, "targets stopped when the recording paused"
    assert free_after > 2.0e6, f"{free_after} bytes free: the recording went past its floor"
    assert "rerun.min_free_mb" in summary["recording_paused"]
    assert json.loads((run_dir / "summary.json").read_text())["targets_sent"] == summary["targets_sent"]
    j = journal(run_dir)
    assert not j.torn and not j.unresolved and len(sent_entries(run_dir)) == summary["targets_sent"]
    assert summary["recording"]
    for path in summary["recording"]:
        rrd_verify(Path(path))


def test_the_recording_keeps_to_its_total_cap_by_deleting_its_oldest_files(tmp_path: Path) -> None:
    import numpy as np

    from edge.recording import Recorder

    rng = np.random.default_rng(0)
    rec = Recorder(
        spec=f"save:{tmp_path / 'rec.rrd'}",
        run_dir=tmp_path,
        jpeg_quality=95,
        image_scale=1.0,
        rotate_mb=0.2,
        max_total_mb=0.7,
        probe_interval_s=0.05,
    )
    for k in range(120):
        rec.log_frame(
            frame_index=k, capture_wall_ns=k, image_rgb=rng.integers(0, 255, (240, 320, 3), np.uint8)
        )
        rec.flush(timeout_s=5.0)
    rec.close()
    kept = sorted(tmp_path.glob("rec-*.rrd"))
    assert kept and kept[0].name != "rec-000.rrd", "no file was deleted"
    assert sum(p.stat().st_size for p in kept) <= 0.7e6 + 0.25e6, [p.stat().st_size for p in kept]
    assert rec.status().paused_reason is None


def test_a_failed_journal_write_stops_spraying_and_exits_5(edge_model: Path, nearly_full_disk: Path) -> None:
    """The journal's disk fills: exit status 5 and a message, no target after the failure, the
    journal ends on a whole line, every line it calls sent reached the autopilot, and
    summary.json is whole or absent, never empty. (Before: a traceback, exit 1, a torn line
    and a 0-byte summary.json.)"""
    run_dir = nearly_full_disk / "run"
    with SimAutopilot(heartbeat_rate_hz=10) as sim:
        args = [sys.executable, "-m", "edge.cli_run", "--run-dir", str(run_dir)]
        for o in overrides(
            edge_model, run_dir, 'rerun.spec="off"', "sim.laps=0", f'link.url="{sim.peer_url}"'
        ):
            args += ["--set", o]
        proc = subprocess.run(
            args,
            cwd=REPO,
            capture_output=True,
            text=True,
            timeout=180,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )
        received = sim.received("NUTSEDGE_SPRAY_TARGET")
    assert proc.returncode == EXIT_JOURNAL_FAILED, proc.stdout + proc.stderr[-3000:]
    assert "stopped spraying: journal write failed" in proc.stderr, proc.stderr[-3000:]
    assert "Traceback" not in proc.stderr
    j = journal(run_dir)
    assert not j.torn, j.torn_tail
    sent = {(int(e["target_id"]), int(e["capture_time_usec"])) for e in sent_entries(run_dir)}
    got = {(int(m["target_id"]), int(m["time_capture_usec"])) for m in received}
    assert sent <= got, "the journal calls a target sent that the autopilot never got"
    unresolved = {int(e["target_id"]) for e in j.unresolved}
    assert {tid for tid, _ in got - sent} <= unresolved, "a target reached the autopilot with no intent line"
    summary = run_dir / "summary.json"
    assert not summary.exists() or json.loads(summary.read_text())["exit_code"] == EXIT_JOURNAL_FAILED
    assert not list(run_dir.glob(".summary.json.tmp*"))


def test_write_json_atomic_leaves_the_old_file_when_the_disk_is_full(nearly_full_disk: Path) -> None:
    path = nearly_full_disk / "summary.json"
    write_json_atomic(path, {"old": True})
    (nearly_full_disk / "more").write_bytes(b"\0" * (shutil.disk_usage(nearly_full_disk).free))
    with pytest.raises(OSError):
        write_json_atomic(path, {"new": "x" * 100_000})
    assert json.loads(path.read_text()) == {"old": True}
    assert not list(nearly_full_disk.glob(".summary.json.tmp*"))
