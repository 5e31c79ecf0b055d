"""MavLink against the simulated autopilot, a real pymavlink peer on UDP loopback."""

from __future__ import annotations

import logging
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from helpers.wait import wait_until

from edge.mavlink.dialect import load_dialect
from edge.mavlink.errors import LinkError
from edge.mavlink.link import MavLink
from edge.mavlink.link_types import SprayTarget
from edge.mavlink.sim_autopilot import SimAutopilot


def make_link(sim: SimAutopilot, cache: Path, **kw: Any) -> MavLink:
    kw.setdefault("heartbeat_timeout_s", 0.6)
    kw.setdefault("timesync_period_s", 0.2)
    return MavLink(url=sim.peer_url, dialect_cache_dir=cache, **kw)


@pytest.fixture
def sim(mavlink_dialect_cache: Path) -> Iterator[SimAutopilot]:
    with SimAutopilot(
        heartbeat_rate_hz=10, ground_speed_mps=0.8, dialect_cache_dir=mavlink_dialect_cache
    ) as s:
        yield s


def target(tid: int, captured_local_ns: int, **kw: Any) -> SprayTarget:
    fields: dict[str, Any] = dict(x_cart_m=0.55, y_cart_m=-0.125, radius_m=0.04, confidence=0.8125)
    fields.update(kw)
    return SprayTarget(target_id=tid, captured_local_ns=captured_local_ns, **fields)


def test_targets_reach_the_peer_with_every_field_and_capture_time_in_its_time_base(
    sim: SimAutopilot, mavlink_dialect_cache: Path
) -> None:
    with make_link(sim, mavlink_dialect_cache) as link:
        link.set_pipeline_healthy(True)
        assert wait_until(lambda: link.healthy), link.health()
        assert link.autopilot_system_id == sim.system_id
        age_ns = 80_000_000
        captured = time.monotonic_ns() - age_ns
        sent = [
            link.send_target(target(100 + i, captured, x_cart_m=0.5 + 0.1 * i, flags=1)) for i in range(3)
        ]
        assert all(r.sent for r in sent), sent
        got = sim.wait_for("NUTSEDGE_SPRAY_TARGET", count=3)
        fix = link.time_fix()
    assert fix is not None
    clock_error_us = fix.uncertainty_ns // 1000 + 2_000  # the link's own bound, plus rounding
    assert [m["target_id"] for m in got] == [100, 101, 102]
    for i, (m, r) in enumerate(zip(got, sent, strict=True)):
        assert m["x_m"] == np.float32(0.5 + 0.1 * i)
        assert m["y_m"] == np.float32(-0.125)
        assert m["radius_m"] == np.float32(0.04)
        assert m["confidence"] == np.float32(0.8125)
        assert m["flags"] == 1 and m["target_system"] == sim.system_id
        assert (m["src_system"], m["src_component"]) == (1, 191)
        assert m["time_capture_usec"] == r.time_capture_usec
        # The peer received it age + transit later, in its own clock (µs since its boot).
        lag_us = m["received_boot_ns"] // 1000 - m["time_capture_usec"]
        # (Upper bound generous: a loaded machine delays the reader thread by tens of ms.)
        assert age_ns // 1000 <= lag_us + clock_error_us < age_ns // 1000 + 500_000, lag_us


def test_heartbeat_only_while_the_pipeline_is_healthy(sim: SimAutopilot, mavlink_dialect_cache: Path) -> None:
    def ours() -> int:
        return sum(1 for m in sim.received("HEARTBEAT") if m["src_component"] == 191)

    with make_link(sim, mavlink_dialect_cache, heartbeat_period_s=0.1, pipeline_healthy_ttl_s=0.5) as link:
        assert wait_until(lambda: link.healthy)
        time.sleep(0.4)
        assert ours() == 0
        link.set_pipeline_healthy(True)
        assert wait_until(lambda: ours() >= 3, timeout_s=2)
        hb = next(m for m in sim.received("HEARTBEAT") if m["src_component"] == 191)
        assert hb["type"] == 18 and hb["autopilot"] == 8  # onboard controller, not an autopilot
        time.sleep(0.7)  # the confirmation expires: a hung daemon stops heartbeating
        n = ours()
        time.sleep(0.4)
        assert ours() == n
        link.set_pipeline_healthy(True)
        assert wait_until(lambda: ours() > n, timeout_s=2)
        link.set_pipeline_healthy(False)
        time.sleep(0.15)
        n = ours()
        time.sleep(0.4)
        assert ours() == n


def test_losing_the_autopilot_heartbeat_refuses_targets_until_it_returns(
    sim: SimAutopilot, mavlink_dialect_cache: Path, caplog: pytest.LogCaptureFixture
) -> None:
    with make_link(sim, mavlink_dialect_cache) as link:
        link.set_pipeline_healthy(True)
        assert wait_until(lambda: link.healthy)
        sim.send_heartbeat = False
        assert wait_until(lambda: not link.healthy, timeout_s=3)
        assert any("heartbeat lost" in r for r in link.health().reasons)
        with caplog.at_level(logging.WARNING, logger="edge.mavlink.link"):
            result = link.send_target(target(1, time.monotonic_ns()))
        assert not result.sent and "heartbeat lost" in result.reason
        assert "heartbeat lost" in caplog.text
        sim.send_heartbeat = True
        link.set_pipeline_healthy(True)
        assert wait_until(lambda: link.healthy, timeout_s=3), link.health()
        assert link.send_target(target(2, time.monotonic_ns())).sent


def test_without_a_time_fix_targets_are_refused_and_the_reason_logged(
    sim: SimAutopilot, mavlink_dialect_cache: Path, caplog: pytest.LogCaptureFixture
) -> None:
    sim.answer_timesync = False
    with make_link(sim, mavlink_dialect_cache) as link:
        link.set_pipeline_healthy(True)
        assert wait_until(lambda: link.autopilot_system_id is not None)
        time.sleep(0.5)
        assert link.time_fix() is None
        with caplog.at_level(logging.WARNING, logger="edge.mavlink.link"):
            result = link.send_target(target(1, time.monotonic_ns()))
        assert not result.sent and "no time fix" in result.reason
        assert "no time fix" in caplog.text
        assert sim.received("NUTSEDGE_SPRAY_TARGET") == []


def test_unhealthy_pipeline_and_invalid_targets_are_refused(
    sim: SimAutopilot, mavlink_dialect_cache: Path
) -> None:
    with make_link(sim, mavlink_dialect_cache) as link:
        assert wait_until(lambda: link.healthy)
        r = link.send_target(target(1, time.monotonic_ns()))
        assert not r.sent and "pipeline" in r.reason
        link.set_pipeline_healthy(True)
        assert "radius_m" in link.send_target(target(2, time.monotonic_ns(), radius_m=0.0)).reason
        assert "not finite" in link.send_target(target(3, time.monotonic_ns(), x_cart_m=float("nan"))).reason
        assert "uint32" in link.send_target(target(2**32, time.monotonic_ns())).reason
        time.sleep(0.2)
        assert sim.received("NUTSEDGE_SPRAY_TARGET") == []


def test_ground_speed_and_heading_come_from_the_autopilot(mavlink_dialect_cache: Path) -> None:
    with (
        SimAutopilot(
            heartbeat_rate_hz=10,
            ground_speed_mps=1.25,
            heading_deg=90,
            dialect_cache_dir=mavlink_dialect_cache,
        ) as sim,
        make_link(sim, mavlink_dialect_cache) as link,
    ):
        assert wait_until(lambda: link.motion() is not None)
        motion = link.motion()
        assert motion is not None and motion.ground_speed_mps == pytest.approx(1.25)
        sim.ground_speed_mps = 0.3
        assert wait_until(
            lambda: (m := link.motion()) is not None and m.ground_speed_mps == pytest.approx(0.3)
        )


def test_command_long_is_acked_or_its_failure_surfaced(
    sim: SimAutopilot, mavlink_dialect_cache: Path
) -> None:
    with make_link(sim, mavlink_dialect_cache) as link:
        assert wait_until(lambda: link.healthy)
        ok = link.wait_command(link.send_command_long(command=181, params=(2, 1)), timeout_s=2)
        assert ok is not None and ok.ok and ok.result_name == "MAV_RESULT_ACCEPTED"
        sim.ack_result = 4  # MAV_RESULT_FAILED
        bad = link.wait_command(link.send_command_long(command=181, params=(2, 0)), timeout_s=2)
        assert bad is not None and not bad.ok and bad.result_name == "MAV_RESULT_FAILED"
        cmd = sim.wait_for("COMMAND_LONG", count=2)[-1]
        assert (cmd["command"], cmd["param1"], cmd["param2"]) == (181, 2.0, 0.0)


def test_a_connection_string_that_cannot_open_raises_link_error(mavlink_dialect_cache: Path) -> None:
    link = MavLink(url="/dev/nutsedge-no-such-tty", dialect_cache_dir=mavlink_dialect_cache)
    with pytest.raises(LinkError, match="connection string"):
        link.start()


def test_the_link_stays_mavlink2_when_the_sim_sends_first(mavlink_dialect_cache: Path) -> None:
    d = load_dialect(cache_dir=mavlink_dialect_cache)
    with SimAutopilot(heartbeat_rate_hz=10, dialect_cache_dir=mavlink_dialect_cache) as sim:
        with make_link(sim, mavlink_dialect_cache) as link:
            link.set_pipeline_healthy(True)
            assert wait_until(lambda: link.healthy)
            assert link.send_target(target(9, time.monotonic_ns())).sent
            sim.wait_for("NUTSEDGE_SPRAY_TARGET")
        frames = [f for f in sim.sent_raw("HEARTBEAT")]
    assert frames and all(f[0] == 0xFD for f in frames)
    assert d.MAVLINK_MSG_ID_NUTSEDGE_SPRAY_TARGET == 52100


def test_the_simulated_autopilot_keeps_only_its_newest_messages(
    mavlink_dialect_cache: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A daemon soaking on the simulator for hours must not grow with the simulator's inbox."""
    import edge.mavlink.sim_autopilot as sim_module

    monkeypatch.setattr(sim_module, "KEEP_RECEIVED", 4)
    with (
        SimAutopilot(heartbeat_rate_hz=10, dialect_cache_dir=mavlink_dialect_cache) as sim,
        make_link(sim, mavlink_dialect_cache) as link,
    ):
        link.set_pipeline_healthy(True)
        assert wait_until(lambda: link.healthy), link.health()
        for i in range(12):
            assert link.send_target(target(200 + i, time.monotonic_ns())).sent
        assert wait_until(lambda: any(m["target_id"] == 211 for m in sim.received("NUTSEDGE_SPRAY_TARGET")))
        kept = sim.received()
        since, total = sim.received_since(0)
    assert len(kept) == 4, [m["mavpackettype"] for m in kept]
    assert len(since) == 4 and total >= 12  # the count goes on past what is kept
    assert kept[-1]["mavpackettype"] != "NUTSEDGE_SPRAY_TARGET" or kept[-1]["target_id"] == 211
