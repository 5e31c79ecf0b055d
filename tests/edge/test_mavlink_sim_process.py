"""The simulated autopilot also runs as its own process and prints what it receives."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

from edge.mavlink.link import MavLink
from edge.mavlink.link_types import SprayTarget


def test_sim_autopilot_process_receives_a_target_and_exits_0_on_sigterm(
    mavlink_dialect_cache: Path, tmp_path: Path
) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    env = dict(os.environ, XDG_CACHE_HOME=str(tmp_path / "xdg"))
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "edge.mavlink.sim_autopilot",
            "--url",
            f"udpin:127.0.0.1:{port}",
            "--speed",
            "0.7",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        env=env,
        text=True,
    )
    try:
        with MavLink(
            url=f"udpout:127.0.0.1:{port}", heartbeat_timeout_s=1.5, dialect_cache_dir=mavlink_dialect_cache
        ) as link:
            link.set_pipeline_healthy(True)
            deadline = time.monotonic() + 30  # a process start (imports, dialect) on a loaded machine
            while not (link.healthy and link.motion() is not None) and time.monotonic() < deadline:
                time.sleep(0.05)  # healthy (heartbeat, time fix) can come before the first motion report
                # A start slower than the pipeline's 3 s TTL (a loaded machine) must not expire it.
                link.set_pipeline_healthy(True)
            assert link.healthy, link.health()
            motion = link.motion()
            assert motion is not None and abs(motion.ground_speed_mps - 0.7) < 1e-6
            assert link.send_target(
                SprayTarget(
                    target_id=31,
                    x_cart_m=0.4,
                    y_cart_m=0.0,
                    radius_m=0.03,
                    confidence=0.5,
                    captured_local_ns=time.monotonic_ns(),
                )
            ).sent
            time.sleep(0.5)
    finally:
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=10)
    assert proc.returncode == 0, err
    records = [json.loads(line) for line in out.splitlines()]
    targets = [r for r in records if r["mavpackettype"] == "NUTSEDGE_SPRAY_TARGET"]
    assert [t["target_id"] for t in targets] == [31]
