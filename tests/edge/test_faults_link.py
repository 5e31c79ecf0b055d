"""Link faults (issue 8): a silent autopilot, one that restarts, forged / replayed / unsigned
frames on a signed link, and a saturated link.

The daemon keeps processing frames; it sends a target only while the autopilot's heartbeat is
fresh and a time fix in the autopilot's current time base exists; whatever it could not send is
journalled as dropped with the link's reason.
"""

from __future__ import annotations

import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from types import ModuleType

import pytest
from _fault_rig import (
    assert_journal_matches_autopilot,
    journal,
    make_daemon,
    sent_entries,
    step_for,
    step_until,
)
from helpers.daemon import autopilot
from helpers.wait import wait_until

from edge.daemon import Daemon
from edge.mavlink.dialect import load_dialect
from edge.mavlink.sim_autopilot import SimAutopilot

MAV_TYPE_GROUND_ROVER, MAV_AUTOPILOT_ARDUPILOTMEGA = 10, 3
REALTIME = ("sim.realtime=true", "camera.fps=10", "sim.speed_mps=0.5")
"""The simulated camera paced in wall time: 16 s over the demo field (unpaced, it would render
the whole field within a second and the run would end with the source)."""


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def link_drop_reasons(run_dir: Path) -> list[str]:
    return [str(e["reason"]) for e in journal(run_dir).entries if e["event"] == "dropped" and e["reason"]]


# ----------------------------------------------------------------------------- silent peer


@pytest.mark.parametrize(
    ("silence", "reason"),
    [("send_heartbeat", "no autopilot heartbeat yet"), ("answer_timesync", "no time fix")],
)
def test_a_silent_autopilot_gets_no_target(
    edge_model: Path, tmp_path: Path, silence: str, reason: str
) -> None:
    """No heartbeat (or no TIMESYNC answer) from the start: the daemon starts, processes frames,
    and every target is dropped with the link's reason; the autopilot receives none."""
    with SimAutopilot(heartbeat_rate_hz=10) as sim:
        setattr(sim, silence, False)
        d = make_daemon(edge_model, tmp_path, f'link.url="{sim.peer_url}"', "run.max_frames=3")
        summary = d.run()
        time.sleep(0.1)
        received = sim.received("NUTSEDGE_SPRAY_TARGET")
    assert summary["frames"] == 3 and summary["targets_sent"] == 0
    assert received == []
    reasons = link_drop_reasons(tmp_path)
    assert reasons and all(r.startswith("link:") and reason in r for r in reasons), reasons
    assert not journal(tmp_path).unresolved


# ----------------------------------------------------------------------------- peer restarts


@pytest.mark.parametrize("gap_s", [1.0, 0.0], ids=["after-heartbeat-timeout", "at-once"])
def test_an_autopilot_restart_resyncs_time_before_targets_flow_again(
    edge_model: Path, tmp_path: Path, gap_s: float
) -> None:
    """The autopilot restarts on the same port (its boot clock starts again at 0). Targets stop
    while its heartbeat is lost, then flow again, each stamped in the new autopilot's time base
    (never in the old one, which would put the capture in its future)."""
    port = free_udp_port()
    url = f"udpin:127.0.0.1:{port}"
    first = SimAutopilot(url=url, heartbeat_rate_hz=10).start()
    d = make_daemon(
        edge_model, tmp_path, f'link.url="udpout:127.0.0.1:{port}"', "link.heartbeat_timeout_s=0.5", *REALTIME
    )
    second: SimAutopilot | None = None
    try:
        d.start()
        assert step_until(d, lambda: len(first.received("NUTSEDGE_SPRAY_TARGET")) > 0, timeout_s=10)
        step_for(d, 1.5)  # the old autopilot's clock runs ahead of the new one's by this much
        time.sleep(0.3)  # no stepping: let the old autopilot read what is still in flight to it
        first.close()
        old_targets = first.received("NUTSEDGE_SPRAY_TARGET")
        time.sleep(gap_s)
        second = SimAutopilot(url=url, heartbeat_rate_hz=10).start()
        sim2 = second
        assert step_until(d, lambda: len(sim2.received("NUTSEDGE_SPRAY_TARGET")) >= 3, timeout_s=10)
        step_for(d, 1.0)
        time.sleep(0.3)  # as for the old one: let the new autopilot read what is still in flight
        new_targets = second.received("NUTSEDGE_SPRAY_TARGET")
        first_contact_ns = int(second.received()[0]["received_boot_ns"])
        assert d.parts.link is not None
        reboots = d.parts.link.autopilot_reboots
    finally:
        d.close()
        if second is not None:
            second.close()
        first.close()
    assert old_targets and new_targets
    # A restart faster than the heartbeat time-out is noticed from the autopilot's clock going
    # back (its next time_boot_ms) and its first TIMESYNC answer; before the link hears anything
    # from the new autopilot it cannot know, so targets of that first moment are not checked.
    heard_ns = first_contact_ns + (300_000_000 if gap_s < 0.5 else 0)
    for m in new_targets:
        if m["received_boot_ns"] < heard_ns:
            continue
        age_us = m["received_boot_ns"] / 1000 - m["time_capture_usec"]
        assert 0 <= age_us < 2e6, f"target {m['target_id']} stamped {age_us / 1e6:.2f} s before it arrived"
    assert any(m["received_boot_ns"] >= heard_ns for m in new_targets)
    if gap_s < 0.5:
        assert reboots == 1
    sent = sent_entries(tmp_path)
    assert all(e["capture_time_usec"] is not None for e in sent)
    assert len(sent) == len(old_targets) + len(new_targets)
    if gap_s > 0.5:
        assert any("heartbeat lost" in r for r in link_drop_reasons(tmp_path))
    assert not journal(tmp_path).unresolved


# ----------------------------------------------------------------------------- signed link


def heartbeat_frame(d: ModuleType, *, key: bytes | None, timestamp_10us: int = 0) -> bytes:
    """A HEARTBEAT as the autopilot (1, 1) would send it, unsigned or signed with ``key``."""
    mav = d.MAVLink(None, srcSystem=1, srcComponent=1)
    if key is not None:
        mav.signing.secret_key, mav.signing.sign_outgoing = key, True
        mav.signing.timestamp, mav.signing.link_id = timestamp_10us, 0
    msg = d.MAVLink_heartbeat_message(MAV_TYPE_GROUND_ROVER, MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, 4, 3)
    return bytes(msg.pack(mav))


def vfr_hud_frame(d: ModuleType, *, ground_speed_mps: float) -> bytes:
    mav = d.MAVLink(None, srcSystem=1, srcComponent=1)
    return bytes(d.MAVLink_vfr_hud_message(0.0, ground_speed_mps, 0, 0, 0.0, 0.0).pack(mav))


@pytest.fixture
def signed_daemon(
    edge_model: Path, tmp_path: Path, mavlink_key: tuple[Path, bytes]
) -> Iterator[tuple[Daemon, ModuleType]]:
    d = make_daemon(
        edge_model,
        tmp_path,
        f'link.signing_key="{mavlink_key[0]}"',
        "link.heartbeat_timeout_s=1.5",
        *REALTIME,
    )
    try:
        d.start()
        assert d.parts.link is not None and d.parts.link.healthy
        yield d, load_dialect()
    finally:
        d.close()


def test_forged_replayed_and_unsigned_frames_are_counted_and_change_nothing(
    signed_daemon: tuple[Daemon, ModuleType], tmp_path: Path
) -> None:
    d, dialect = signed_daemon
    assert d.parts.link is not None
    link, sim = d.parts.link, autopilot(d)
    assert step_until(d, lambda: d.stats.sent > 0, timeout_s=10)
    speed_before = link.motion()
    assert speed_before is not None and speed_before.ground_speed_mps < 5.0
    genuine = sim.sent_raw("HEARTBEAT")[-1]
    captured = sim.sent_raw("HEARTBEAT")[0]  # older than what the link has accepted since
    future = int(time.time() - 1420070400 + 86400) * 100_000
    before = link.rejects()
    for _ in range(3):
        sim.send_raw(heartbeat_frame(dialect, key=None))  # unsigned
        sim.send_raw(vfr_hud_frame(dialect, ground_speed_mps=42.0))  # unsigned, would change speed
        sim.send_raw(genuine[:-1] + bytes([genuine[-1] ^ 0xFF]))  # signature tampered
        sim.send_raw(heartbeat_frame(dialect, key=b"w" * 32, timestamp_10us=future))  # wrong key
        sim.send_raw(captured)  # replayed
    assert wait_until(
        lambda: (
            link.rejects().unsigned - before.unsigned >= 6
            and link.rejects().bad_signature - before.bad_signature >= 6
            and link.rejects().replayed - before.replayed >= 3
        ),
        timeout_s=3,
    ), link.rejects()
    step_for(d, 0.3)
    motion = link.motion()
    assert motion is None or motion.ground_speed_mps < 5.0, "an unsigned VFR_HUD was used"
    assert link.healthy, link.health()
    # The autopilot goes silent; an attacker's heartbeats alone must not keep the link alive.
    sim.send_heartbeat = False
    sent_before = len(sim.received("NUTSEDGE_SPRAY_TARGET"))
    deadline = time.monotonic() + 2.5
    while time.monotonic() < deadline:
        for frame in (heartbeat_frame(dialect, key=None), captured, genuine):
            sim.send_raw(frame)
        d.step()
    assert not link.healthy
    assert any("heartbeat lost" in r for r in link.health().reasons)
    sent_silent = len(sim.received("NUTSEDGE_SPRAY_TARGET"))
    step_for(d, 0.5)
    assert len(sim.received("NUTSEDGE_SPRAY_TARGET")) == sent_silent
    assert sent_silent >= sent_before  # until the heartbeat time-out passes, targets are allowed
    received = sim.received("NUTSEDGE_SPRAY_TARGET")
    assert received and all(m["signed"] for m in received)
    assert any("heartbeat lost" in r for r in link_drop_reasons(tmp_path))
    assert_journal_matches_autopilot(tmp_path, received)


# ----------------------------------------------------------------------------- saturated link

FLOODER = r"""
import socket, sys, time
port, seconds = int(sys.argv[1]), float(sys.argv[2])
frames = [bytes.fromhex(h) for h in sys.argv[3:]]
sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
end, n = time.monotonic() + seconds, 0
while time.monotonic() < end:
    for f in frames:
        try:
            sock.sendto(f, ("127.0.0.1", port))
            n += 1
        except OSError:
            pass
print(n)
"""


def test_a_saturated_link_keeps_the_frame_rate_and_stays_correct(edge_model: Path, tmp_path: Path) -> None:
    """Another process floods the daemon's MAVLink port for a second with junk and with valid
    frames that concern nobody (a GCS heartbeat, a target for another system)."""
    dialect = load_dialect()
    other = dialect.MAVLink(None, srcSystem=42, srcComponent=190)
    frames = [
        bytes(range(256)),  # junk
        b"\xfd" + bytes(40),  # a MAVLink 2 start byte then garbage
        bytes(dialect.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3).pack(other)),  # a GCS
        bytes(dialect.MAVLink_vfr_hud_message(0.0, 42.0, 0, 0, 0.0, 0.0).pack(other)),  # not our autopilot
    ]
    d = make_daemon(edge_model, tmp_path, *REALTIME)
    try:
        d.start()
        assert d.parts.link is not None
        link, sim = d.parts.link, autopilot(d)
        port = link.local_port  # the daemon's own UDP port (pymavlink's socket)
        step_for(d, 1.0)
        base_fps = step_for(d, 2.0) / 2.0
        flood = subprocess.Popen(
            [sys.executable, "-c", FLOODER, str(port), "1.5", *(f.hex() for f in frames)],
            stdout=subprocess.PIPE,
            text=True,
        )
        try:
            time.sleep(0.2)
            sent_before = d.stats.sent
            flood_fps = step_for(d, 1.0) / 1.0
            sent_during = d.stats.sent - sent_before
        finally:
            packets = int(flood.communicate(timeout=10)[0])
        healthy_after = wait_until(lambda: link.healthy, timeout_s=3)
        step_for(d, 0.5)
        rejects = link.rejects()
        motion = link.motion()
        time.sleep(0.2)
        received = sim.received("NUTSEDGE_SPRAY_TARGET")
    finally:
        d.close()
    print(f"flood: {packets} packets; fps {base_fps:.1f} before, {flood_fps:.1f} during; rejects {rejects}")
    assert packets > 1000, "the flood did not happen"
    assert rejects.bad_data > 0, "the junk never reached the parser"
    assert flood_fps >= 0.5 * base_fps, (base_fps, flood_fps)
    assert sent_during > 0
    assert healthy_after
    assert motion is None or motion.ground_speed_mps < 5.0
    assert_journal_matches_autopilot(tmp_path, received)
    assert not journal(tmp_path).unresolved
