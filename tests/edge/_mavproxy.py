"""Shared by the MAVProxy tests: start MAVProxy as a router between an autopilot and the daemon."""

from __future__ import annotations

import subprocess
from pathlib import Path


def start_mavproxy_router(
    mavproxy: Path, *, master_port: int, out_port: int, cwd: Path
) -> subprocess.Popen[bytes]:
    """MAVProxy as a router: the autopilot on ``master_port`` is its master, the daemon connects
    to ``out_port``. The caller terminates it."""
    return subprocess.Popen(
        [
            str(mavproxy.parent / "python"),
            str(mavproxy),
            f"--master=udpout:127.0.0.1:{master_port}",  # the autopilot is MAVProxy's master
            f"--out=udpin:127.0.0.1:{out_port}",  # the daemon connects here
            "--daemon",
            "--nowait",
            "--no-state",
            "--default-modules=",
            "--source-system=250",
        ],
        cwd=cwd,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
    )
