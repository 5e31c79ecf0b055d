"""Through a real router: daemon link -> MAVProxy -> simulated autopilot, signed end to end."""

from __future__ import annotations

import socket
import time
from pathlib import Path

import numpy as np
from _mavproxy import start_mavproxy_router
from helpers.wait import wait_until

from edge.mavlink.link import MavLink
from edge.mavlink.link_types import SprayTarget
from edge.mavlink.relay import MAV_CMD_DO_REPEAT_RELAY
from edge.mavlink.sim_autopilot import SimAutopilot


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_signed_targets_and_commands_cross_mavproxy(
    mavlink_mavproxy: Path, mavlink_key: tuple[Path, bytes], mavlink_dialect_cache: Path, tmp_path: Path
) -> None:
    key_path, key = mavlink_key
    with SimAutopilot(heartbeat_rate_hz=5, signing_key=key, dialect_cache_dir=mavlink_dialect_cache) as sim:
        router_port = free_udp_port()
        router = start_mavproxy_router(
            mavlink_mavproxy, master_port=sim.port, out_port=router_port, cwd=tmp_path
        )
        try:
            with MavLink(
                url=f"udpout:127.0.0.1:{router_port}",
                signing_key_path=key_path,
                heartbeat_timeout_s=1.0,
                timesync_period_s=0.2,
                dialect_cache_dir=mavlink_dialect_cache,
            ) as link:

                def healthy() -> bool:  # the pipeline's word lasts 3 s: a slow router outlasts it
                    link.set_pipeline_healthy(True)
                    return link.healthy

                assert wait_until(healthy, timeout_s=15, poll_s=0.02), link.health()
                captured = time.monotonic_ns()
                sent = link.send_target(
                    SprayTarget(
                        target_id=4242,
                        x_cart_m=0.7,
                        y_cart_m=0.15,
                        radius_m=0.06,
                        confidence=0.625,
                        captured_local_ns=captured,
                        flags=2,
                    )
                )
                assert sent.sent, sent
                got = sim.wait_for("NUTSEDGE_SPRAY_TARGET", timeout_s=5)
                ack = link.wait_command(
                    link.send_command_long(command=MAV_CMD_DO_REPEAT_RELAY, params=(1, 1, 0.25)), timeout_s=3
                )
                rejects = link.rejects()
        finally:
            router.terminate()
            log = router.communicate(timeout=10)[0].decode(errors="replace")
    assert got, f"nothing crossed MAVProxy; its output:\n{log[-2000:]}"
    m = got[0]
    assert m["signed"] is True and (m["src_system"], m["src_component"]) == (1, 191)
    assert m["target_id"] == 4242 and m["flags"] == 2 and m["time_capture_usec"] == sent.time_capture_usec
    for name, value in [("x_m", 0.7), ("y_m", 0.15), ("radius_m", 0.06), ("confidence", 0.625)]:
        assert m[name] == np.float32(value), name
    assert ack is not None and ack.ok, ack
    assert rejects.bad_signature == 0 and rejects.replayed == 0
    assert sim.sigcheck is not None and sim.sigcheck.counts.bad_signature == 0
