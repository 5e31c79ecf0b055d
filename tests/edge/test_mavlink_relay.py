"""Relay mode: timing from ground speed (pure maths), then per-nozzle COMMAND_LONG to a real peer."""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from helpers.wait import wait_until

from edge.mavlink.link import MavLink
from edge.mavlink.link_types import CommandOutcome, SprayTarget
from edge.mavlink.relay import (
    MAV_CMD_DO_REPEAT_RELAY,
    MAV_CMD_DO_SET_RELAY,
    Nozzle,
    RelayLimits,
    RelaySprayer,
    nozzles_for,
    relay_timing,
)
from edge.mavlink.sim_autopilot import SimAutopilot

BAR = (
    Nozzle(relay_instance=0, y_cart_m=-0.2, half_width_m=0.1),
    Nozzle(relay_instance=1, y_cart_m=0.0, half_width_m=0.1),
    Nozzle(relay_instance=2, y_cart_m=0.2, half_width_m=0.1),
)


def collect_outcomes(sprayer: RelaySprayer, *, count: int, timeout_s: float = 3.0) -> list[CommandOutcome]:
    got: list[CommandOutcome] = []
    deadline = time.monotonic() + timeout_s
    while len(got) < count and time.monotonic() < deadline:
        got += sprayer.take_outcomes()
        time.sleep(0.01)
    return got


def test_delay_is_offset_over_speed_and_on_time_length_over_speed() -> None:
    t = relay_timing(offset_m=0.6, plant_length_m=0.1, ground_speed_mps=0.5)
    assert t.ok and t.delay_s == pytest.approx(1.2) and t.on_time_s == pytest.approx(0.2)


def test_timing_is_clamped_and_impossible_cases_refused() -> None:
    limits = RelayLimits(min_speed_mps=0.1, min_on_s=0.1, max_on_s=0.5, max_delay_s=3.0)
    assert (
        relay_timing(offset_m=0.1, plant_length_m=0.01, ground_speed_mps=1.0, limits=limits).on_time_s == 0.1
    )
    assert (
        relay_timing(offset_m=0.1, plant_length_m=0.3, ground_speed_mps=0.2, limits=limits).on_time_s == 0.5
    )
    assert (
        "ground speed"
        in relay_timing(offset_m=0.5, plant_length_m=0.1, ground_speed_mps=0.05, limits=limits).reason
    )
    assert (
        "exceeds"
        in relay_timing(offset_m=2.0, plant_length_m=0.1, ground_speed_mps=0.5, limits=limits).reason
    )
    assert "passed" in relay_timing(offset_m=-0.2, plant_length_m=0.1, ground_speed_mps=0.5).reason
    assert (
        "not finite" in relay_timing(offset_m=float("nan"), plant_length_m=0.1, ground_speed_mps=0.5).reason
    )
    # Half the plant passed: spray the other half, now.
    half = relay_timing(offset_m=-0.05, plant_length_m=0.1, ground_speed_mps=0.5)
    assert half.delay_s == 0.0 and half.on_time_s == pytest.approx(0.1)


def test_nozzles_are_chosen_by_lateral_overlap() -> None:
    assert [n.relay_instance for n in nozzles_for(y_cart_m=0.0, radius_m=0.02, nozzles=BAR)] == [1]
    assert [n.relay_instance for n in nozzles_for(y_cart_m=0.1, radius_m=0.03, nozzles=BAR)] == [1, 2]
    assert nozzles_for(y_cart_m=0.6, radius_m=0.05, nozzles=BAR) == ()
    assert nozzles_for(y_cart_m=0.0, radius_m=0.05, nozzles=()) == ()


@pytest.fixture
def sim_link(mavlink_dialect_cache: Path) -> Iterator[tuple[SimAutopilot, MavLink]]:
    with (
        SimAutopilot(
            heartbeat_rate_hz=10, ground_speed_mps=1.0, dialect_cache_dir=mavlink_dialect_cache
        ) as sim,
        MavLink(
            url=sim.peer_url,
            heartbeat_timeout_s=0.6,
            timesync_period_s=0.2,
            dialect_cache_dir=mavlink_dialect_cache,
        ) as link,
    ):
        assert wait_until(lambda: link.healthy and link.motion() is not None), link.health()
        yield sim, link


def plant(x_m: float, y_m: float, r_m: float = 0.05, tid: int = 1) -> SprayTarget:
    return SprayTarget(
        target_id=tid,
        x_cart_m=x_m,
        y_cart_m=y_m,
        radius_m=r_m,
        confidence=0.9,
        captured_local_ns=time.monotonic_ns(),
    )


def test_repeat_relay_fires_at_the_delay_with_the_on_time_and_is_acked(
    sim_link: tuple[SimAutopilot, MavLink],
) -> None:
    sim, link = sim_link
    with RelaySprayer(link=link, nozzles=BAR, nozzle_x_cart_m=0.0) as sprayer:
        t0_boot_ns = sim.time_boot_ns()
        plan = sprayer.submit(plant(x_m=0.35, y_m=0.1, r_m=0.05))  # leading edge 0.3 m ahead at 1 m/s
        assert plan.scheduled and plan.relay_instances == (1, 2)
        assert plan.timing is not None and plan.timing.delay_s == pytest.approx(0.3, abs=0.01)
        cmds = sim.wait_for("COMMAND_LONG", count=2, timeout_s=3)
        acks = collect_outcomes(sprayer, count=2)
    assert [(o.ok, o.command) for o in acks] == [(True, MAV_CMD_DO_REPEAT_RELAY)] * 2
    assert len(cmds) == 2
    assert {c["param1"] for c in cmds} == {1.0, 2.0}
    for c in cmds:
        assert c["command"] == MAV_CMD_DO_REPEAT_RELAY and c["param2"] == 1.0
        fired_s = (c["received_boot_ns"] - t0_boot_ns) / 1e9
        assert 0.28 <= fired_s <= 0.45, fired_s
        # Open until the trailing edge passes: 0.3 s + 2 r / v = 0.4 s after submit, even if fired late.
        assert fired_s + c["param3"] == pytest.approx(0.4, abs=0.03)


def test_a_refused_command_ack_is_surfaced(sim_link: tuple[SimAutopilot, MavLink]) -> None:
    sim, link = sim_link
    sim.ack_result = 2  # MAV_RESULT_DENIED, as ArduPilot answers for a relay that is not configured
    with RelaySprayer(link=link, nozzles=BAR) as sprayer:
        assert sprayer.submit(plant(x_m=0.1, y_m=-0.2)).scheduled
        got = collect_outcomes(sprayer, count=1)
    assert [(o.ok, o.result_name, o.params[0]) for o in got] == [(False, "MAV_RESULT_DENIED", 0.0)]


def test_set_relay_mode_opens_then_closes_and_merges_overlapping_plants(
    sim_link: tuple[SimAutopilot, MavLink],
) -> None:
    sim, link = sim_link
    with RelaySprayer(link=link, nozzles=BAR, mode="set") as sprayer:
        assert sprayer.submit(plant(x_m=0.15, y_m=0.0, r_m=0.05, tid=1)).scheduled
        assert sprayer.submit(plant(x_m=0.22, y_m=0.0, r_m=0.05, tid=2)).scheduled  # overlaps the first
        cmds = sim.wait_for("COMMAND_LONG", count=2, timeout_s=3)
        time.sleep(0.3)
        cmds = sim.received("COMMAND_LONG")
    assert [(c["command"], c["param1"], c["param2"]) for c in cmds] == [
        (MAV_CMD_DO_SET_RELAY, 1.0, 1.0),
        (MAV_CMD_DO_SET_RELAY, 1.0, 0.0),
    ]
    open_s = (cmds[1]["received_boot_ns"] - cmds[0]["received_boot_ns"]) / 1e9
    assert open_s == pytest.approx(0.17, abs=0.05)  # from 0.10 m to 0.27 m at 1 m/s


def test_heartbeat_loss_drops_pulses_not_yet_fired(sim_link: tuple[SimAutopilot, MavLink]) -> None:
    sim, link = sim_link
    with RelaySprayer(link=link, nozzles=BAR) as sprayer:
        assert sprayer.submit(plant(x_m=1.6, y_m=0.0)).scheduled  # fires in ~1.55 s
        sim.send_heartbeat = False
        assert wait_until(lambda: sprayer.dropped_unhealthy == 1, timeout_s=3)
        time.sleep(0.8)
        refused = sprayer.submit(plant(x_m=0.5, y_m=0.0))
    assert sim.received("COMMAND_LONG") == []
    assert not refused.scheduled and "heartbeat lost" in refused.reason


def test_a_stopped_cart_or_a_plant_off_the_bar_is_refused(sim_link: tuple[SimAutopilot, MavLink]) -> None:
    sim, link = sim_link
    sprayer = RelaySprayer(link=link, nozzles=BAR)
    assert "outside the nozzle bar" in sprayer.submit(plant(x_m=0.5, y_m=0.9)).reason
    sim.ground_speed_mps = 0.0
    assert wait_until(lambda: (m := link.motion()) is not None and m.ground_speed_mps == 0.0)
    assert "ground speed" in sprayer.submit(plant(x_m=0.5, y_m=0.0)).reason
