"""Process faults (issue 8): SIGTERM and SIGKILL mid-run, and a full disk under the recording.

SIGTERM: exit 0, spraying stopped, a complete journal that matches what the autopilot received,
a recording ``rerun rrd verify`` accepts. SIGKILL: nothing the journal calls sent is missing at
the autopilot, nothing reached the autopilot without a durable intent line first (write-ahead),
a torn tail (if any) is reported by ``read_journal`` and cut by the next start. Disk full for the
recording: the daemon sprays on, the recorder pauses (its storage budget) or says it is
unhealthy, the journal is unaffected (tests/edge/test_faults_disk.py has the budget itself).
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from _fault_rig import (
    assert_journal_matches_autopilot,
    journal,
    make_daemon,
    overrides,
    sent_entries,
    step_for,
    step_until,
)
from helpers.daemon import autopilot as daemon_autopilot

from edge.mavlink.sim_autopilot import SimAutopilot

REPO = Path(__file__).resolve().parents[2]
REALTIME = ("sim.realtime=true", "camera.fps=10", "sim.speed_mps=0.5")


@pytest.fixture
def autopilot() -> Iterator[SimAutopilot]:
    with SimAutopilot(heartbeat_rate_hz=10, ground_speed_mps=0.5) as sim:
        yield sim


def start_daemon_process(model: Path, run_dir: Path, sim: SimAutopilot) -> subprocess.Popen[str]:
    args = [sys.executable, "-m", "edge.cli_run", "--run-dir", str(run_dir)]
    for o in overrides(model, run_dir, *REALTIME, f'link.url="{sim.peer_url}"'):
        args += ["--set", o]
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    return subprocess.Popen(
        args, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env
    )


def wait_for_sent(proc: subprocess.Popen[str], run_dir: Path, count: int, timeout_s: float = 60) -> None:
    path = run_dir / "targets.jsonl"
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if path.exists() and path.read_text().count('"event":"sent"') >= count:
            return
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.05)
    raise AssertionError(f"fewer than {count} targets sent within {timeout_s} s")


def rrd_verify(path: Path) -> None:
    rerun = Path(sys.executable).parent / "rerun"
    proc = subprocess.run(
        [str(rerun), "rrd", "verify", str(path)], capture_output=True, text=True, timeout=60
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr


def settled_received(sim: SimAutopilot, mtype: str = "NUTSEDGE_SPRAY_TARGET") -> list[dict[str, Any]]:
    """What the autopilot received once nothing more arrives (loopback UDP: well under 0.3 s)."""
    got = sim.received(mtype)
    while True:
        time.sleep(0.3)
        again = sim.received(mtype)
        if len(again) == len(got):
            return again
        got = again


def test_sigterm_mid_run_stops_spraying_and_leaves_everything_complete(
    edge_model: Path, tmp_path: Path, autopilot: SimAutopilot
) -> None:
    run_dir = tmp_path / "run"
    proc = start_daemon_process(edge_model, run_dir, autopilot)
    try:
        wait_for_sent(proc, run_dir, count=8)
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0, err[-3000:]
    assert "stopped: SIGTERM" in out
    received = settled_received(autopilot)
    heartbeats = len(autopilot.received("HEARTBEAT"))
    time.sleep(1.2)  # longer than the link's heartbeat period: the daemon is silent now
    assert len(autopilot.received("HEARTBEAT")) == heartbeats
    j = journal(run_dir)
    assert not j.torn and not j.unresolved
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["stop_reason"] == "SIGTERM"
    assert summary["targets_sent"] == len(sent_entries(run_dir)) >= 8
    assert_journal_matches_autopilot(run_dir, received)
    assert summary["recording"]
    for path in summary["recording"]:
        rrd_verify(Path(path))


def test_sigkill_mid_run_loses_no_journalled_target(
    edge_model: Path, tmp_path: Path, autopilot: SimAutopilot
) -> None:
    run_dir = tmp_path / "run"
    proc = start_daemon_process(edge_model, run_dir, autopilot)
    try:
        wait_for_sent(proc, run_dir, count=8)
        proc.send_signal(signal.SIGKILL)
        proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == -signal.SIGKILL
    received = settled_received(autopilot)
    j = journal(run_dir)
    # Whatever the kill left (a torn last line is possible), every complete line is kept.
    if j.torn:
        assert b"\n" not in j.torn_tail
    entries = j.entries
    assert [e["seq"] for e in entries] == list(range(len(entries)))
    sent = [e for e in entries if e["event"] == "sent"]
    assert len(sent) >= 8
    # 1. Every target the journal calls sent reached the autopilot.
    got = {(int(m["target_id"]), int(m["time_capture_usec"])) for m in received}
    missing = [e for e in sent if (int(e["target_id"]), int(e["capture_time_usec"])) not in got]
    assert not missing, missing
    # 2. Nothing reached the autopilot without a durable intent first (write-ahead).
    intents = [e for e in entries if e["event"] == "intent"]
    for m in received:
        assert any(
            e["target_id"] == m["target_id"] and abs(e["x_cart_m"] - m["x_m"]) < 1e-3 for e in intents
        ), f"target {m['target_id']} reached the autopilot with no intent in the journal"
    # 3. Intents without an outcome can only be those of the frame the kill interrupted.
    unresolved_frames = {e["frame_index"] for e in j.unresolved}
    assert len(unresolved_frames) <= 1
    # The next start on the same run directory cuts a torn tail and appends after it.
    d = make_daemon(edge_model, run_dir, f'link.url="{autopilot.peer_url}"', "run.max_frames=2")
    d.run()
    assert d.parts.journal is not None and d.parts.journal.recovered_torn_bytes == j.torn_tail
    after = journal(run_dir)
    assert not after.torn
    assert after.entries[: len(entries)] == entries
    assert [e["seq"] for e in after.entries] == list(range(len(after.entries)))


# ----------------------------------------------------------------------------- disk full


@pytest.fixture
def full_disk(tmp_path: Path) -> Iterator[Path]:
    """A 1 MiB tmpfs filled to all but ~48 kB (root only: skipped, saying so, elsewhere)."""
    mount = tmp_path / "tiny"
    mount.mkdir()
    if shutil.which("mount") is None:
        pytest.skip("no `mount` command to make a small tmpfs for the disk-full test")
    made = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", "size=1m", "tmpfs", str(mount)], capture_output=True, text=True
    )
    if made.returncode != 0:
        pytest.skip(f"cannot mount a 1 MiB tmpfs here (needs root): {made.stderr.strip()}")
    try:
        free = shutil.disk_usage(mount).free
        (mount / "filler").write_bytes(b"\0" * max(free - 48_000, 0))
        yield mount
    finally:
        subprocess.run(["umount", "-l", str(mount)], capture_output=True)


def test_a_full_disk_under_the_recording_does_not_stop_spraying(
    edge_model: Path, tmp_path: Path, full_disk: Path
) -> None:
    run_dir = tmp_path / "run"
    d = make_daemon(
        edge_model,
        run_dir,
        *REALTIME,
        f'rerun.spec="save:{full_disk / "rec.rrd"}"',
        "rerun.image_scale=1.0",
        "rerun.jpeg_quality=95",
    )
    try:
        d.start()
        assert d.parts.recorder is not None
        recorder = d.parts.recorder
        assert step_until(d, lambda: d.stats.sent > 0, timeout_s=10)
        # The storage budget pauses the recording (rerun.min_free_mb), or, below its floor,
        # the SDK's failed write makes the recorder unhealthy: either way spraying goes on.
        assert step_until(
            d, lambda: not recorder.healthy or recorder.status().paused_reason is not None, timeout_s=10
        ), recorder.status()
        status = recorder.status()
        sent_at_full = d.stats.sent
        frames = step_for(d, 2.0)
        assert d.stats.sent > sent_at_full, "targets stopped when the recording's disk filled"
        received = settled_received(daemon_autopilot(d))
    finally:
        summary = d.close()
    print("recorder status when the disk was full:", status)
    assert frames >= 10, f"{frames} frames in 2 s at 10 fps"
    assert (status.paused_reason is not None and "rerun.min_free_mb" in status.paused_reason) or (
        status.errors > 0 and status.last_error is not None and "disk full" in status.last_error
    ), status
    assert summary["targets_sent"] == len(sent_entries(run_dir))
    j = journal(run_dir)
    assert not j.torn and not j.unresolved
    assert_journal_matches_autopilot(run_dir, received)
