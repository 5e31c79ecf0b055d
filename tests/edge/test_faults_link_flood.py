"""A UDP garbage flood at the link's port (issue 13): heartbeat and TIMESYNC keep the link
healthy through it and the noise is counted. Before, ~2 000 junk datagrams a second starved
both (pymavlink's reader parsed the noise byte by byte into the same buffer as genuine frames)
and targets stopped for longer than the flood itself."""

from __future__ import annotations

import os
import random
import socket
import threading
import time
from pathlib import Path

import pytest
from helpers.wait import wait_until

from edge.mavlink.dialect import load_dialect
from edge.mavlink.frames import split_datagram
from edge.mavlink.link import MavLink
from edge.mavlink.sim_autopilot import SimAutopilot


def flood(port: int, *, rate_per_s: float, seconds: float) -> int:
    """Junk datagrams (half with the MAVLink 2 magic first) at ``rate_per_s``; returns the count."""
    rng = random.Random(0)
    junk = [(b"\xfd" if k % 2 else b"") + os.urandom(rng.randint(40, 200)) for k in range(256)]
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    n, t0 = 0, time.monotonic()
    while time.monotonic() - t0 < seconds:
        sock.sendto(junk[n % len(junk)], ("127.0.0.1", port))
        n += 1
        if n % 20 == 0:
            delay = t0 + n / rate_per_s - time.monotonic()
            if delay > 0:
                time.sleep(delay)
    sock.close()
    return n


@pytest.mark.parametrize("burst", [False, True])
def test_a_garbage_flood_does_not_make_the_link_unhealthy(burst: bool) -> None:
    """A 1 Hz autopilot heartbeat (ArduPilot's default) and a 3 s time-out: 5 s of 3 000 junk
    datagrams a second, or 40 000 as fast as they go; the link must stay healthy throughout."""
    with SimAutopilot(heartbeat_rate_hz=1.0) as sim:
        link = MavLink(url=sim.peer_url, heartbeat_timeout_s=3.0).start()
        try:
            link.set_pipeline_healthy(True)
            assert wait_until(lambda: link.healthy, timeout_s=8), link.health()
            port = link.local_port  # the link's own UDP socket
            sent: list[int] = []
            rate, seconds = (1e9, 0.5) if burst else (3000.0, 5.0)
            flooder = threading.Thread(
                target=lambda: sent.append(flood(port, rate_per_s=rate, seconds=seconds))
            )
            flooder.start()
            unhealthy: list[tuple[str, ...]] = []
            while flooder.is_alive():
                link.set_pipeline_healthy(True)
                h = link.health()
                if not h.healthy:
                    unhealthy.append(h.reasons)
                time.sleep(0.02)
            flooder.join()
            t_end = time.monotonic() + 3.5  # past one heartbeat time-out after the flood
            while time.monotonic() < t_end:
                link.set_pipeline_healthy(True)
                h = link.health()
                if not h.healthy:
                    unhealthy.append(h.reasons)
                time.sleep(0.02)
            rejects = link.rejects()
        finally:
            link.close()
    assert sent and sent[0] > 1000, "the flood did not happen"
    assert unhealthy == [], f"unhealthy {len(unhealthy)}x during the flood, e.g. {unhealthy[:1]}"
    assert rejects.garbage_datagrams > 0.5 * sent[0], rejects


def test_split_datagram_takes_whole_frames_and_discards_the_rest() -> None:
    v2 = b"\xfd\x02\x00" + bytes(7) + b"ab" + b"cc"  # header 10, payload 2, crc 2
    v1 = b"\xfe\x01" + bytes(4) + b"x" + b"cc"
    frames, junk = split_datagram(v2 + v1, max_frames=8)
    assert frames == [v2, v1] and junk == 0
    assert split_datagram(v2 + b"noise", max_frames=8) == ([v2], 1)
    assert split_datagram(b"noise" + v2, max_frames=8) == ([], 1)
    assert split_datagram(v2[:-1], max_frames=8) == ([], 1)  # cut short
    assert split_datagram(v2 * 3, max_frames=2) == ([v2, v2], 1)  # bounded work per datagram


def test_a_burst_of_signed_frames_is_decoded_in_arrival_order(mavlink_key: tuple[Path, bytes]) -> None:
    """Signed frames whose timestamps rise must be decoded in the order they came: a reader
    that put HEARTBEAT first rejected the frames before it as replayed (seen through MAVProxy)."""
    key_path, key = mavlink_key
    dialect = load_dialect()
    mav = dialect.MAVLink(None, srcSystem=7, srcComponent=1)
    mav.signing.secret_key, mav.signing.sign_outgoing = key, True
    mav.signing.timestamp = int((time.time() - 1420070400) * 100_000)
    frames = []
    for k in range(200):
        msg = (
            dialect.MAVLink_heartbeat_message(10, 3, 0, 0, 4, 3)
            if k % 4 == 3
            else dialect.MAVLink_vfr_hud_message(0.0, 0.5, 0, 0, 0.0, 0.0)
        )
        frames.append(bytes(msg.pack(mav)))
    link = MavLink(url="udpin:127.0.0.1:0", signing_key_path=key_path).start()
    try:
        port = link.local_port
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
            for f in frames:  # faster than one reader turn: one burst
                sock.sendto(f, ("127.0.0.1", port))
        assert wait_until(lambda: link.autopilot_system_id == 7, timeout_s=3)
        time.sleep(0.3)
        rejects = link.rejects()
    finally:
        link.close()
    assert rejects.replayed == 0 and rejects.bad_signature == 0 and rejects.unsigned == 0, rejects
