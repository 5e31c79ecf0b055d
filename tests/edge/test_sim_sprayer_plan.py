"""The scoring sprayer's pure parts: speed profile integration, nozzle planning, scoring."""

from __future__ import annotations

import json
import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from edge.field import load_field
from edge.mavlink.relay import MAV_CMD_DO_REPEAT_RELAY, MAV_CMD_DO_SET_RELAY
from edge.sim.motion import CartMotion, ProfileError, SpeedProfile
from edge.sim.nozzles import NozzleBar
from edge.sim.plan import (
    RelayEvent,
    Spray,
    TargetVersion,
    relay_commands,
    sprays_from_commands,
    target_commands,
)
from edge.sim.score import ScoreRegion, footprint_extent_m, off_strip, score_sprays, seen_region, write_score

BAR = NozzleBar.evenly(count=4, width_m=0.4, footprint_depth_m=0.02, valve_latency_s=0.02)
"""Bands [-0.2, -0.1], [-0.1, 0], [0, 0.1], [0.1, 0.2] (nozzle indices 0..3, relays 0..3)."""


def test_profile_distance_is_the_integral_of_speed_and_its_inverse_is_exact() -> None:
    p = SpeedProfile.from_knots([(0.0, 0.0), (2.0, 1.0), (4.0, 1.0), (5.0, 0.5)])
    assert p.distance_m(2.0) == pytest.approx(1.0)
    assert p.distance_m(1.0) == pytest.approx(0.25)
    assert p.distance_m(3.0) == pytest.approx(2.0)
    ts = np.linspace(0, 7, 70001)
    speeds = np.array([p.speed_mps(t) for t in ts])
    integral = np.concatenate([[0.0], np.cumsum((speeds[1:] + speeds[:-1]) / 2 * np.diff(ts))])
    dist = np.array([p.distance_m(t) for t in ts])
    assert np.max(np.abs(integral - dist)) < 1e-6
    for d in (0.0, 0.1, 0.25, 1.0, 2.5, 3.4, 5.0):
        assert p.distance_m(p.time_at_distance_s(d)) == pytest.approx(d, abs=1e-9)
    assert p.time_at_distance_s(0.25) == pytest.approx(1.0)


def test_profile_that_stops_never_reaches_further_and_bad_knots_are_refused() -> None:
    stop = SpeedProfile.from_knots([(0.0, 1.0), (1.0, 0.0)])
    assert stop.distance_m(10.0) == pytest.approx(0.5)
    assert math.isinf(stop.time_at_distance_s(0.6))
    assert SpeedProfile.parse("0:0.5,4:1.0").to_knots() == [(0.0, 0.5), (4.0, 1.0)]
    assert SpeedProfile.parse("2:1.0").to_knots() == [(0.0, 1.0), (2.0, 1.0)]
    for bad in ("0:1,0:2", "0:-1", "fast", "0:1,x:2"):
        with pytest.raises(ProfileError):
            SpeedProfile.parse(bad)


def test_cart_motion_stands_still_until_started() -> None:
    m = CartMotion(profile=SpeedProfile.constant(2.0), start_x_m=1.5)
    assert m.position_m(123) == 1.5 and m.speed_mps(123) == 0.0
    t0 = m.start(1_000_000_000)
    assert m.start(5) == t0  # the first start wins
    assert m.position_m(1_500_000_000) == pytest.approx(2.5)
    assert m.time_at_position_s(2.5) == pytest.approx(0.5)


def version(tid: int, t_recv: float, x: float, y: float, flags: int = 1) -> TargetVersion:
    return TargetVersion(
        target_id=tid,
        flags=flags,
        t_received_s=t_recv,
        t_capture_s=0.0,
        x_field_m=x,
        y_field_m=y,
        radius_m=0.03,
        confidence=0.9,
    )


def plan(versions: list[TargetVersion], lead_s: float = 0.02) -> tuple[list[Spray], list[int]]:
    m = CartMotion(profile=SpeedProfile.constant(1.0))
    cmds, late = target_commands(versions, bar=BAR, time_at_position_s=m.time_at_position_s, lead_s=lead_s)
    return sprays_from_commands(cmds, bar=BAR, position_at_s=m.position_at_s), late


def test_a_target_opens_the_nozzle_over_it_while_the_bar_passes() -> None:
    sprays, late = plan([version(7, 0.1, 0.5, 0.05)])
    assert late == [] and len(sprays) == 1
    s = sprays[0]
    assert s.nozzle == 2 and s.target_ids == (7,) and (s.y0_m, s.y1_m) == pytest.approx((0.0, 0.1))
    # Latency compensated: the valve is open while the bar is over [x - r, x + r] exactly.
    assert (s.t_open_s, s.t_close_s) == pytest.approx((0.47, 0.53))
    assert (s.x0_m, s.x1_m) == pytest.approx((0.46, 0.54))  # plus half the footprint depth
    uncompensated, _ = plan([version(7, 0.1, 0.5, 0.05)], lead_s=0.0)
    assert uncompensated[0].x0_m == pytest.approx(0.48)  # 20 ms late at 1 m/s = 2 cm
    both, _ = plan([version(8, 0.1, 1.0, 0.0)])  # on the border of two bands: both nozzles
    assert sorted(s.nozzle for s in both) == [1, 2]


def test_updates_move_what_is_left_cancel_closes_and_late_targets_are_reported() -> None:
    sprays, _ = plan([version(1, 0.1, 0.5, 0.05), version(1, 0.48, 0.55, 0.05, flags=2)])
    assert [(round(s.t_open_s, 3), round(s.t_close_s, 3)) for s in sprays] == [(0.47, 0.5), (0.52, 0.58)]
    cancelled, late = plan([version(2, 0.1, 0.5, 0.05), version(2, 0.2, 0.5, 0.05, flags=4)])
    assert cancelled == [] and late == []
    passed, late = plan([version(3, 0.6, 0.5, 0.05)])
    assert passed == [] and late == [3]
    merged, _ = plan([version(4, 0.1, 0.50, 0.05), version(5, 0.1, 0.53, 0.05)])
    assert len(merged) == 1 and merged[0].target_ids == (4, 5)


def test_relay_commands_open_their_nozzle_at_receipt_plus_latency() -> None:
    events = [
        RelayEvent(relay_instance=1, command=MAV_CMD_DO_REPEAT_RELAY, t_received_s=1.0, value=0.1),
        RelayEvent(relay_instance=3, command=MAV_CMD_DO_SET_RELAY, t_received_s=2.0, value=1.0),
        RelayEvent(relay_instance=3, command=MAV_CMD_DO_SET_RELAY, t_received_s=2.2, value=0.0),
        RelayEvent(relay_instance=9, command=MAV_CMD_DO_SET_RELAY, t_received_s=2.0, value=1.0),  # no such
    ]
    m = CartMotion(profile=SpeedProfile.constant(0.5))
    sprays = sprays_from_commands(relay_commands(events, bar=BAR), bar=BAR, position_at_s=m.position_at_s)
    assert [(s.nozzle, round(s.t_open_s, 3), round(s.t_close_s, 3)) for s in sprays] == [
        (1, 1.02, 1.12),
        (3, 2.02, 2.22),
    ]
    assert sprays[0].x0_m == pytest.approx(0.51 - 0.01) and sprays[0].target_ids == ()
    left_on = relay_commands(events[1:2], bar=BAR)
    assert sprays_from_commands(left_on, bar=BAR, position_at_s=m.position_at_s) == []
    clipped = sprays_from_commands(left_on, bar=BAR, position_at_s=m.position_at_s, t_end_s=3.0)
    assert clipped[0].t_close_s == 3.0


def _field(tmp_path: Path) -> Path:
    plants = [
        {"id": 10, "center_m": [1.0, 0.05], "radius_m": 0.05},  # sprayed
        {"id": 11, "center_m": [2.0, -0.15], "radius_m": 0.05},  # missed
        {"id": 12, "center_m": [5.0, 0.0], "radius_m": 0.05},  # outside the scored region
    ]
    doc = {
        "format": "nutsedge-field",
        "version": 1,
        "image": "none.jpg",
        "px_per_m": 100,
        "length_m": 6,
        "width_m": 0.6,
        "plants": plants,
    }
    (tmp_path / "field.json").write_text(json.dumps(doc))
    return tmp_path / "field.json"


def spray(x0: float, x1: float, nozzle: int, ids: tuple[int, ...]) -> Spray:
    n = BAR.nozzles[nozzle]
    return Spray(
        nozzle=nozzle,
        relay_instance=n.relay_instance,
        x0_m=x0,
        x1_m=x1,
        y0_m=n.y_cart_m - n.half_width_m,
        y1_m=n.y_cart_m + n.half_width_m,
        t_open_s=x0,
        t_close_s=x1,
        target_ids=ids,
    )


def test_score_counts_hits_misses_false_sprays_area_and_errors(tmp_path: Path) -> None:
    field = load_field(_field(tmp_path))
    sprays = [spray(0.97, 1.03, 2, (1,)), spray(3.0, 3.1, 3, (2,))]
    targets = [
        TargetVersion(
            target_id=1,
            flags=1,
            t_received_s=0.5,
            t_capture_s=0.4,
            x_field_m=1.01,
            y_field_m=0.05,
            radius_m=0.03,
            confidence=0.9,
        ),
        TargetVersion(
            target_id=2,
            flags=1,
            t_received_s=2.6,
            t_capture_s=2.5,
            x_field_m=3.05,
            y_field_m=0.15,
            radius_m=0.03,
            confidence=0.9,
        ),
    ]
    region = ScoreRegion(x_range_m=(0.5, 4.0), y_range_m=(-0.2, 0.2))
    s = score_sprays(field_map=field, sprays=sprays, targets=targets, region=region, bar_width_m=BAR.width_m)
    assert (s.plants_counted, s.hit, s.missed, s.sprays, s.false_sprays) == (2, 1, 1, 2, 1)
    assert s.false_spray_indices == (1,) and s.hit_rate == pytest.approx(0.5)
    assert s.sprayed_area_m2 == pytest.approx(0.06 * 0.1 + 0.1 * 0.1)
    assert s.herbicide_pct == pytest.approx(100 * 0.016 / (3.5 * 0.4))
    assert (s.targets, s.false_targets, s.position_error_cm_p50) == (2, 1, pytest.approx(1.0))
    assert s.capture_to_spray_ms_p50 == pytest.approx(1000 * ((0.97 - 0.4) + (3.0 - 2.5)) / 2, abs=0.01)
    assert s.capture_to_receipt_ms_p50 == pytest.approx(100.0, abs=0.01)
    empty = score_sprays(field_map=field, sprays=[], targets=[], region=region, bar_width_m=0.4)
    assert (empty.hit, empty.missed, empty.position_error_cm_p50, empty.capture_to_spray_ms_p50) == (
        0,
        2,
        None,
        None,
    )
    paths = write_score(tmp_path / "out", score=s, sprays=sprays, targets=targets, field_map=field)
    doc = json.loads(paths["json"].read_text())
    assert doc["score"]["hit"] == 1 and len(doc["sprays"]) == 2
    png = cv2.imread(str(paths["png"]))
    assert png is not None and png.shape[1] == 500  # 2 m rows at 250 px/m
    assert "hit_rate" in s.table().splitlines()[0]


def test_past_the_strip_side_nothing_is_scored(tmp_path: Path) -> None:
    """The truth ends at the strip's sides (y = ±0.3 m here); the simulated camera shows a
    reflection past them. A target there is neither false nor an error sample, and a spray
    aimed only at such targets is no false spray; one on bare turf inside the strip still is."""
    plants = [{"id": 0, "center_m": [2.0, 0.27], "radius_m": 0.05}]
    doc = {"format": "nutsedge-field", "version": 1, "image": "none.jpg", "px_per_m": 100}
    (tmp_path / "field.json").write_text(json.dumps({**doc, "length_m": 6, "width_m": 0.6, "plants": plants}))
    field = load_field(tmp_path / "field.json")
    assert (
        off_strip(0.31, field.width_m)
        and off_strip(-0.31, field.width_m)
        and not off_strip(0.29, field.width_m)
    )

    def rect(x: float, y0: float, y1: float, ids: tuple[int, ...]) -> Spray:
        return Spray(
            nozzle=7,
            relay_instance=7,
            x0_m=x - 0.02,
            x1_m=x + 0.02,
            y0_m=y0,
            y1_m=y1,
            t_open_s=x,
            t_close_s=x + 0.04,
            target_ids=ids,
        )

    def target(tid: int, x: float, y: float) -> TargetVersion:
        return TargetVersion(
            target_id=tid,
            flags=1,
            t_received_s=x,
            t_capture_s=x - 0.1,
            x_field_m=x,
            y_field_m=y,
            radius_m=0.03,
            confidence=0.99,
        )

    # 1: past the +y side, 5.3 cm from the plant (outside its disc); 2: past the -y side;
    # 3: bare turf inside the strip; 4: on the plant, 1 cm from its centre.
    targets = [target(1, 3.0, 0.315), target(2, 4.0, -0.31), target(3, 5.0, 0.1), target(4, 2.0, 0.28)]
    sprays = [rect(3.0, 0.2625, 0.35, (1,)), rect(4.0, -0.35, -0.2625, (2,)), rect(5.0, 0.0, 0.0875, (3,))]
    region = ScoreRegion(x_range_m=(0.5, 5.5), y_range_m=(-0.35, 0.35))
    s = score_sprays(field_map=field, sprays=sprays, targets=targets, region=region, bar_width_m=0.7)
    assert s.false_spray_indices == (2,) and s.false_targets == 1 and s.off_strip_targets == 2
    assert s.position_errors_m == (pytest.approx(0.01),) and (s.plants_counted, s.hit) == (1, 0)
    assert s.headline()["off_strip_targets"] == 2


def test_the_seen_region_is_the_swept_footprint_cut_to_the_bar_and_a_lost_corner_is_left_out() -> None:
    """edge.sim.score.seen_region: x from the first frame's near edge to the last frame's far edge
    (less the margin), y the footprint's span cut to the bar; a corner whose ray misses the ground
    (NaN, a tilted camera) does not make the region NaN."""
    fp = np.array([[0.3, -0.33], [0.8, -0.36], [0.8, 0.36], [0.3, 0.33]])
    region = seen_region(
        cart_x_first_m=1.0, cart_x_last_m=5.0, footprint_cart_m=fp, bar_y_range_m=(-0.3, 0.4), margin_m=0.05
    )
    assert region.x_range_m == pytest.approx((1.35, 5.75))
    assert region.y_range_m == pytest.approx((-0.3, 0.36))
    lost = fp.copy()
    lost[1] = np.nan
    assert footprint_extent_m(lost) == ((0.3, 0.8), (-0.33, 0.36))
    region = seen_region(cart_x_first_m=0.0, cart_x_last_m=1.0, footprint_cart_m=lost, bar_y_range_m=(-1, 1))
    assert region.x_range_m == pytest.approx((0.3, 1.8)) and region.y_range_m == pytest.approx((-0.33, 0.36))
    with pytest.raises(ValueError, match="no corner"):
        footprint_extent_m(np.full((4, 2), np.nan))
