"""The scoring sprayer as a real MAVLink peer: a target and a relay command sent by hand from a
``MavLink`` on loopback open the right nozzle at the right time; the process form exits 0 on
SIGTERM with its score written."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from edge.mavlink.link import MavLink
from edge.mavlink.link_types import SprayTarget
from edge.mavlink.relay import MAV_CMD_DO_REPEAT_RELAY
from edge.sim.motion import CartMotion, SpeedProfile
from edge.sim.nozzles import NozzleBar
from edge.sim.sprayer import ScoringSprayer

REPO = Path(__file__).resolve().parents[2]
BAR = NozzleBar.evenly(count=4, width_m=0.4, valve_latency_s=0.02)


@pytest.fixture
def sprayer_and_link() -> Iterator[tuple[ScoringSprayer, MavLink]]:
    motion = CartMotion(profile=SpeedProfile.constant(1.0), start_x_m=2.0)
    sprayer = ScoringSprayer(url="udpin:127.0.0.1:0", motion=motion, bar=BAR, heartbeat_rate_hz=5).start()
    motion.start()
    link = MavLink(url=sprayer.peer_url, timesync_period_s=0.2).start()
    try:
        deadline = time.monotonic() + 5
        while not link.healthy and time.monotonic() < deadline:
            link.set_pipeline_healthy(True)
            time.sleep(0.02)
        assert link.healthy, link.health().reasons
        yield sprayer, link
    finally:
        link.close()
        sprayer.close()


def test_a_target_sent_by_hand_opens_the_right_nozzle_at_the_right_time(
    sprayer_and_link: tuple[ScoringSprayer, MavLink],
) -> None:
    sprayer, link = sprayer_and_link
    motion = sprayer.motion
    captured = time.monotonic_ns()
    truth_x = motion.position_m(captured) + 0.30  # the plant: 30 cm ahead of the bar at capture
    target = SprayTarget(
        target_id=42, x_cart_m=0.30, y_cart_m=-0.15, radius_m=0.03, confidence=0.9, captured_local_ns=captured
    )
    assert link.send_target(target).sent
    sprayer.wait_for("NUTSEDGE_SPRAY_TARGET", timeout_s=2.0)
    (v,) = sprayer.targets()
    # The capture time came back through TIMESYNC into the sprayer's time base: field x agrees
    # with the truth to the clock error the link itself states (half its best round trip; a
    # loaded machine makes that several ms), plus 1 ms for the µs/ms rounding, at 1 m/s.
    fix = link.time_fix()
    assert fix is not None
    clock_tolerance_m = 1.0 * (fix.uncertainty_ns / 1e9 + 0.001)
    assert v.x_field_m == pytest.approx(truth_x, abs=clock_tolerance_m)
    assert v.y_field_m == pytest.approx(-0.15)
    assert sprayer.sprays() == []  # the bar is still 30 cm short of the plant
    # The nozzle opens where the sprayer believes the plant's near edge is (x - r), on time.
    t_open_expected = motion.time_at_position_s(v.x_field_m - 0.03)
    while sprayer.now_s() < t_open_expected + 0.1:
        time.sleep(0.01)
    (s,) = sprayer.sprays()
    assert s.nozzle == 0 and s.relay_instance == 0 and s.target_ids == (42,)  # band [-0.2, -0.1]
    assert s.t_open_s == pytest.approx(t_open_expected, abs=0.003)
    assert s.x0_m + BAR.footprint_depth_m / 2 == pytest.approx(v.x_field_m - 0.03, abs=0.003)
    assert s.t_close_s < sprayer.now_s()  # closed again: the bar passed x + r
    assert s.contains(truth_x, -0.15)
    assert s.x1_m - s.x0_m == pytest.approx(0.06 + BAR.footprint_depth_m, abs=1e-6)
    assert sprayer.late_targets() == []


def test_relay_commands_open_their_nozzle(sprayer_and_link: tuple[ScoringSprayer, MavLink]) -> None:
    sprayer, link = sprayer_and_link
    ticket = link.send_command_long(command=MAV_CMD_DO_REPEAT_RELAY, params=(2.0, 1.0, 0.15))
    outcome = link.wait_command(ticket, timeout_s=2.0)
    assert outcome is not None and outcome.ok
    (e,) = sprayer.relay_events()
    assert e.relay_instance == 2 and e.value == pytest.approx(0.15)
    (s,) = sprayer.sprays(until_s=1e9)
    assert s.nozzle == 2 and s.target_ids == ()
    assert s.t_close_s - s.t_open_s == pytest.approx(0.15)
    assert s.t_open_s == pytest.approx(e.t_received_s + BAR.valve_latency_s)


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def test_sim_sprayer_process_scores_on_sigterm(tmp_path: Path) -> None:
    port = _free_udp_port()
    args = [
        sys.executable,
        "-m",
        "edge.cli_sim",
        "--url",
        f"udpin:127.0.0.1:{port}",
        "--speed",
        "2.0",
        "--start-x-m",
        "1.2",
        "--score-out",
        str(tmp_path / "score"),
    ]
    proc = subprocess.Popen(
        args,
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    try:
        with MavLink(url=f"udpout:127.0.0.1:{port}", timesync_period_s=0.2) as link:
            deadline = time.monotonic() + 20
            while not link.healthy and time.monotonic() < deadline:
                assert proc.poll() is None, proc.communicate()
                link.set_pipeline_healthy(True)
                time.sleep(0.05)
            assert link.healthy, link.health().reasons
            # A target 20 cm ahead of the bar, on the centre line; the sprayer must spray it.
            sent = link.send_target(
                SprayTarget(
                    target_id=1,
                    x_cart_m=0.2,
                    y_cart_m=0.0,
                    radius_m=0.03,
                    confidence=0.9,
                    captured_local_ns=time.monotonic_ns(),
                )
            )
            assert sent.sent
            time.sleep(0.4)  # the bar reaches the target (0.2 m at 2 m/s) and passes it
    finally:
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=30)
    assert proc.returncode == 0, err[-2000:]
    assert "hit_rate" in out
    doc = json.loads((tmp_path / "score" / "score.json").read_text())
    assert len(doc["targets"]) == 1 and len(doc["sprays"]) >= 1
    assert doc["sprays"][0]["target_ids"] == [1]
    assert (tmp_path / "score" / "score.png").stat().st_size > 1000
