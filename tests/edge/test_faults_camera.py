"""Camera faults (issue 8): corrupt, wrong-size and frozen frames; the camera lost mid-run and back.

The daemon keeps running, drops and counts bad frames by reason, sends no target from them, and
sends again once good frames return. A lost camera stops the link's heartbeat (the pipeline is
not healthy) until it is back.
"""

from __future__ import annotations

import contextlib
import socket
import threading
import time
from pathlib import Path
from typing import Any

import pytest
from _fault_rig import (
    assert_journal_matches_autopilot,
    journal,
    make_daemon,
    scripted_camera,
    sent_entries,
    step_until,
)
from helpers.daemon import autopilot
from helpers.wait import wait_until

from edge.sdnotify import Notifier

DEVICE = 'camera.source="/dev/video-scripted"'
FAST_RETRY = ("camera.retry_initial_s=0.05", "camera.retry_max_s=0.1")


def heartbeat_times_ns(received: list[dict[str, Any]], sim_minus_mono_ns: int) -> list[int]:
    """When the autopilot received each message of the daemon's link (component 191; HEARTBEAT
    or targets), in this process's time.monotonic_ns."""
    return [int(m["received_boot_ns"]) - sim_minus_mono_ns for m in received if m["src_component"] == 191]


def test_bad_frames_are_dropped_by_reason_and_targets_resume(
    edge_model: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    d = make_daemon(edge_model, tmp_path, DEVICE, *FAST_RETRY)
    script = [
        (4, "good"),
        (2, "corrupt_empty"),
        (2, "corrupt_dtype"),
        (1, "corrupt_grey"),
        (3, "wrong_size"),
        (3, "frozen"),
        (1, "none"),  # unplugged and back at once: counted as lost, reopened
        (2, "good"),
    ]
    try:
        with scripted_camera(monkeypatch, d, script) as cam:
            d.start()
            assert step_until(d, lambda: cam.script_done and d.stats.sent > 0, timeout_s=20)
            frames_at_end_of_script = d.stats.frames
            assert step_until(d, lambda: d.stats.frames >= frames_at_end_of_script + 3, timeout_s=10)
            assert d.parts.grabber is not None
            drops = dict(d.parts.grabber.stats.dropped)
            reconnects = d.parts.grabber.stats.reconnects
            received = autopilot(d).wait_for("NUTSEDGE_SPRAY_TARGET", count=d.stats.sent, timeout_s=2.0)
    finally:
        summary = d.close()
    assert drops == {"corrupt": 5, "wrong_size": 3, "frozen": 3, "camera_lost": 1}, drops
    assert reconnects == 1
    assert summary["camera_drops"]["corrupt"] == 5
    j = journal(tmp_path)
    assert not j.torn and not j.unresolved
    frames_journalled = {int(e["frame_index"]) for e in j.entries}
    assert not frames_journalled & cam.bad_indices, "a target came from a bad frame"
    last_bad = max(cam.bad_indices)
    assert any(int(e["frame_index"]) > last_bad for e in sent_entries(tmp_path)), "targets did not resume"
    assert_journal_matches_autopilot(tmp_path, received)


@pytest.mark.parametrize("how", ["raise", "none"])
def test_a_lost_camera_stops_the_heartbeat_and_targets_until_it_returns(
    edge_model: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, how: str
) -> None:
    d = make_daemon(edge_model, tmp_path, DEVICE, *FAST_RETRY)
    try:
        with scripted_camera(monkeypatch, d, [(4, "good"), (1, how)], down_s=5.0) as cam:
            d.start()
            assert d.parts.link is not None and d.parts.grabber is not None
            grabber, sim = d.parts.grabber, autopilot(d)
            sim_minus_mono_ns = sim.time_boot_ns() - time.monotonic_ns()
            assert step_until(d, lambda: cam.lost_at is not None, timeout_s=10)
            sent_before_loss = d.stats.sent
            assert sent_before_loss > 0
            # After 2 s without a good frame the next step stops confirming the pipeline.
            assert step_until(d, lambda: not grabber.healthy(max_age_s=2.0), timeout_s=4)
            assert d.step(), "the loop must keep running without frames"
            quiet_from_ns = time.monotonic_ns() + 50_000_000  # a heartbeat already in flight
            assert step_until(d, lambda: cam.returned_at is not None, timeout_s=6)
            assert cam.returned_at is not None and cam.lost_at is not None
            quiet_to_ns = int(cam.returned_at * 1e9)
            lost_ns = int(cam.lost_at * 1e9)
            # Back: frames, targets and the heartbeat again.
            assert step_until(d, lambda: d.stats.sent > sent_before_loss, timeout_s=10)
            assert wait_until(
                lambda: any(
                    t > quiet_to_ns for t in heartbeat_times_ns(sim.received("HEARTBEAT"), sim_minus_mono_ns)
                ),
                timeout_s=3,
            ), "heartbeats did not resume"
            assert grabber.stats.dropped["camera_lost"] == 1
            assert grabber.stats.reconnects == 1
            received = sim.received("NUTSEDGE_SPRAY_TARGET")
            heartbeats = heartbeat_times_ns(sim.received("HEARTBEAT"), sim_minus_mono_ns)
    finally:
        d.close()
    assert quiet_to_ns - quiet_from_ns > 1.2e9, "the test's quiet window is shorter than a heartbeat period"
    during = [t for t in heartbeats if quiet_from_ns < t < quiet_to_ns]
    assert during == [], f"the link heartbeated {len(during)}x while the camera was lost"
    j = journal(tmp_path)
    assert not j.torn and not j.unresolved
    # The frames read before the loss may still be in the loop a while (the test's latency budget
    # is 10 s; on this slow machine they once sent targets over a second after the loss,
    # 2026-12-18), but once the grabber is unhealthy the loop has none left: from then on
    # nothing may be journaled or sent.
    settled_ns = max(lost_ns + 1_000_000_000, quiet_from_ns)
    assert not [e for e in j.entries if settled_ns < e["t_mono_ns"] < quiet_to_ns], "targets while lost"
    targets_at = heartbeat_times_ns(received, sim_minus_mono_ns)
    assert not [t for t in targets_at if settled_ns < t < quiet_to_ns], "targets while lost"
    assert_journal_matches_autopilot(tmp_path, received)


def test_the_loop_feeds_the_watchdog_while_it_reconnects_the_camera(
    edge_model: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A camera outage longer than WatchdogSec is the daemon's own reconnect, not a systemd kill:
    WATCHDOG=1 keeps coming from the loop while no frame does, STATUS= says the camera is lost
    (and back), and no target leaves meanwhile."""
    sock_path = str(tmp_path / "notify.sock")
    listener = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    listener.bind(sock_path)
    listener.settimeout(0.1)
    got: list[tuple[float, bytes]] = []
    stop = threading.Event()

    def receive() -> None:
        while not stop.is_set():
            with contextlib.suppress(TimeoutError):
                got.append((time.monotonic(), listener.recv(4096)))

    receiver = threading.Thread(target=receive, daemon=True)
    receiver.start()
    d = make_daemon(edge_model, tmp_path / "run", DEVICE, *FAST_RETRY)
    d.notifier = Notifier(socket_path=sock_path, env={"WATCHDOG_USEC": "1000000"})  # WatchdogSec=1
    try:
        with scripted_camera(monkeypatch, d, [(3, "good"), (1, "raise")], down_s=4.0) as cam:
            d.start()
            assert step_until(d, lambda: cam.returned_at is not None, timeout_s=15)
            assert step_until(d, lambda: d.stats.frames > 3, timeout_s=10)
    finally:
        d.close()
        stop.set()
        receiver.join(timeout=2)
        listener.close()
    assert cam.lost_at is not None and cam.returned_at is not None
    lost, back = cam.lost_at, cam.returned_at
    assert back - lost >= 3.0, "the outage must outlast the watchdog interval several times"
    pings = [t for t, m in got if m == b"WATCHDOG=1" and lost + 0.5 < t < back]
    assert len(pings) >= 2, f"{len(pings)} watchdog pings in a {back - lost:.1f} s camera outage"
    statuses = [m.decode() for _, m in got if m.startswith(b"STATUS=")]
    lost_at_status = [i for i, s in enumerate(statuses) if "camera lost" in s]
    assert lost_at_status, statuses
    assert any("processing frames" in s for s in statuses[lost_at_status[0] :]), statuses
    j = journal(tmp_path / "run")
    assert not [e for e in j.entries if lost + 1.0 < e["t_mono_ns"] / 1e9 < back], "targets while lost"
