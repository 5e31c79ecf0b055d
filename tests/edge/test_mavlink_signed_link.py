"""A signed link: outgoing frames signed; unsigned, forged and replayed frames rejected and counted."""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path
from types import ModuleType

import pytest
from helpers.wait import wait_until

from edge.mavlink.dialect import load_dialect
from edge.mavlink.link import MavLink
from edge.mavlink.link_types import SprayTarget
from edge.mavlink.sim_autopilot import SimAutopilot

MAV_TYPE_GROUND_ROVER, MAV_AUTOPILOT_ARDUPILOTMEGA = 10, 3


def heartbeat_frame(d: ModuleType, *, key: bytes | None, timestamp_10us: int = 0, link_id: int = 0) -> bytes:
    """A HEARTBEAT as the autopilot (1, 1) would send it, unsigned or signed with ``key``."""
    mav = d.MAVLink(None, srcSystem=1, srcComponent=1)
    if key is not None:
        mav.signing.secret_key, mav.signing.sign_outgoing = key, True
        mav.signing.timestamp, mav.signing.link_id = timestamp_10us, link_id
    msg = d.MAVLink_heartbeat_message(MAV_TYPE_GROUND_ROVER, MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, 4, 3)
    return bytes(msg.pack(mav))


@pytest.fixture
def signed_pair(
    mavlink_key: tuple[Path, bytes], mavlink_dialect_cache: Path
) -> Iterator[tuple[SimAutopilot, MavLink]]:
    path, key = mavlink_key
    with (
        SimAutopilot(heartbeat_rate_hz=10, signing_key=key, dialect_cache_dir=mavlink_dialect_cache) as sim,
        MavLink(
            url=sim.peer_url,
            signing_key_path=path,
            heartbeat_timeout_s=0.6,
            timesync_period_s=0.2,
            dialect_cache_dir=mavlink_dialect_cache,
        ) as link,
    ):
        link.set_pipeline_healthy(True)
        assert wait_until(lambda: link.healthy), link.health()
        yield sim, link


def test_outgoing_frames_are_signed_and_the_peer_verifies_them(
    signed_pair: tuple[SimAutopilot, MavLink],
) -> None:
    sim, link = signed_pair
    assert link.send_target(
        SprayTarget(
            target_id=5,
            x_cart_m=0.5,
            y_cart_m=0.0,
            radius_m=0.05,
            confidence=0.9,
            captured_local_ns=time.monotonic_ns(),
        )
    ).sent
    got = sim.wait_for("NUTSEDGE_SPRAY_TARGET")
    assert got and got[0]["signed"] is True
    assert all(m["signed"] for m in sim.received())
    assert sim.sigcheck is not None and sim.sigcheck.counts.bad_signature == 0
    assert link.rejects().total == 0


def test_unsigned_frames_are_rejected_and_counted(
    signed_pair: tuple[SimAutopilot, MavLink], mavlink_dialect_cache: Path
) -> None:
    sim, link = signed_pair
    d = load_dialect(cache_dir=mavlink_dialect_cache)
    for _ in range(3):
        sim.send_raw(heartbeat_frame(d, key=None))
    assert wait_until(lambda: link.rejects().unsigned == 3), link.rejects()
    assert link.rejects().bad_signature == 0


def test_forged_frames_are_rejected_counted_and_do_not_keep_the_link_alive(
    signed_pair: tuple[SimAutopilot, MavLink], mavlink_dialect_cache: Path
) -> None:
    sim, link = signed_pair
    d = load_dialect(cache_dir=mavlink_dialect_cache)
    genuine = sim.sent_raw("HEARTBEAT")[-1]
    tampered = genuine[:-1] + bytes([genuine[-1] ^ 0xFF])  # signature byte flipped (CRC still right)
    sim.send_raw(tampered)
    # Signed with the wrong key and a timestamp a day ahead: with pymavlink's own check this
    # would set the stream's timestamp and make every later genuine frame look replayed.
    future = int(time.time() - 1420070400 + 86400) * 100_000
    sim.send_raw(heartbeat_frame(d, key=b"w" * 32, timestamp_10us=future, link_id=genuine[-13]))
    assert wait_until(lambda: link.rejects().bad_signature == 2), link.rejects()
    time.sleep(1.0)  # longer than the heartbeat time-out: genuine heartbeats still accepted
    assert link.healthy, link.health()
    # The attacker alone cannot keep a silent autopilot "alive".
    sim.send_heartbeat = False
    deadline = time.monotonic() + 1.5
    while time.monotonic() < deadline:
        sim.send_raw(heartbeat_frame(d, key=None))
        sim.send_raw(heartbeat_frame(d, key=b"w" * 32, timestamp_10us=future + 1))
        time.sleep(0.05)
    assert not link.healthy
    assert any("heartbeat lost" in r for r in link.health().reasons)


def test_a_replayed_signed_frame_is_rejected_and_counted(signed_pair: tuple[SimAutopilot, MavLink]) -> None:
    sim, link = signed_pair
    assert wait_until(lambda: len(sim.sent_raw("HEARTBEAT")) >= 3)
    captured = sim.sent_raw("HEARTBEAT")[-2]
    time.sleep(0.2)  # a later heartbeat has been accepted too: the captured frame is in the past
    before = link.rejects()
    for _ in range(2):
        sim.send_raw(captured)
    assert wait_until(lambda: link.rejects().replayed == before.replayed + 2), link.rejects()
    assert link.rejects().bad_signature == before.bad_signature


def test_a_signed_link_never_trusts_an_unsigned_autopilot(
    mavlink_key: tuple[Path, bytes], mavlink_dialect_cache: Path
) -> None:
    path, _ = mavlink_key
    with (
        SimAutopilot(heartbeat_rate_hz=10, dialect_cache_dir=mavlink_dialect_cache) as sim,
        MavLink(url=sim.peer_url, signing_key_path=path, dialect_cache_dir=mavlink_dialect_cache) as link,
    ):
        assert wait_until(lambda: link.rejects().unsigned >= 5)
        assert link.autopilot_system_id is None and not link.healthy
