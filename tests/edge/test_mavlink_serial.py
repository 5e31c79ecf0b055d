"""The serial MAVLink path for real: MavLink and the simulated autopilot each open a serial port
(pyserial through pymavlink's ``mavserial``), joined by two pseudo-terminal pairs and a null-modem
thread in the test (what ``socat pty,raw pty,raw`` does), so heartbeats, TIMESYNC and targets cross
a tty line discipline in both directions.
"""

from __future__ import annotations

import contextlib
import json
import os
import select
import subprocess
import sys
import threading
import time
import tty
from collections.abc import Iterator
from pathlib import Path

import pytest
from helpers.wait import wait_until

from edge.mavlink.link import MavLink
from edge.mavlink.link_types import SprayTarget
from edge.mavlink.sim_autopilot import SimAutopilot

REPO = Path(__file__).resolve().parents[2]


class NullModem:
    """Two pty pairs whose master ends are cross-connected: bytes written to one slave device
    come out of the other. ``a`` and ``b`` are the slave device paths (``/dev/pts/N``)."""

    def __init__(self) -> None:
        self._fds: list[int] = []
        masters, names = [], []
        for _ in range(2):
            master, slave = os.openpty()
            tty.setraw(slave)  # no echo, no line editing until pyserial opens it (raw as well)
            self._fds += [master, slave]  # the slave stays open here so the master never reads EIO
            masters.append(master)
            names.append(os.ttyname(slave))
        self.a, self.b = names
        self._masters = masters
        self.bytes_a_to_b = 0
        self.bytes_b_to_a = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="null-modem", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        ma, mb = self._masters
        while not self._stop.is_set():
            ready, _, _ = select.select([ma, mb], [], [], 0.05)
            for fd in ready:
                try:
                    data = os.read(fd, 4096)
                except OSError:
                    continue
                os.write(mb if fd == ma else ma, data)
                if fd == ma:
                    self.bytes_a_to_b += len(data)
                else:
                    self.bytes_b_to_a += len(data)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        for fd in self._fds:
            with contextlib.suppress(OSError):
                os.close(fd)


@pytest.fixture
def modem() -> Iterator[NullModem]:
    m = NullModem()
    yield m
    m.close()


def test_targets_cross_a_serial_line_to_the_autopilot(modem: NullModem, mavlink_dialect_cache: Path) -> None:
    with (
        SimAutopilot(url=modem.b, heartbeat_rate_hz=10, dialect_cache_dir=mavlink_dialect_cache) as sim,
        MavLink(
            url=modem.a,
            baud=115200,
            heartbeat_timeout_s=1.0,
            timesync_period_s=0.2,
            dialect_cache_dir=mavlink_dialect_cache,
        ) as link,
    ):
        link.set_pipeline_healthy(True)
        assert wait_until(
            lambda: (link.set_pipeline_healthy(True), link.healthy)[1], timeout_s=10.0, poll_s=0.02
        ), link.health()
        assert link.autopilot_system_id == sim.system_id
        assert link.time_fix() is not None
        result = link.send_target(
            SprayTarget(
                target_id=7,
                x_cart_m=0.42,
                y_cart_m=-0.1,
                radius_m=0.03,
                confidence=0.9,
                captured_local_ns=time.monotonic_ns(),
            )
        )
        assert result.sent, result.reason
        got = sim.wait_for("NUTSEDGE_SPRAY_TARGET", timeout_s=5.0)
        assert got[0]["target_id"] == 7
        assert abs(got[0]["x_m"] - 0.42) < 1e-6 and abs(got[0]["y_m"] + 0.1) < 1e-6
        # The link's own heartbeat went the other way over the same line.
        assert sim.wait_for("HEARTBEAT", timeout_s=5.0)
    assert modem.bytes_a_to_b > 0 and modem.bytes_b_to_a > 0


def test_nutsedge_run_sends_over_a_serial_link_with_baud(
    modem: NullModem, mavlink_dialect_cache: Path, tmp_path: Path
) -> None:
    """`nutsedge run --link /dev/pts/N --baud 115200` as an operator types it, against the
    simulated autopilot on the other end of the line."""
    with SimAutopilot(url=modem.b, heartbeat_rate_hz=10, ground_speed_mps=1.0) as sim:
        proc = subprocess.run(
            [
                sys.executable,
                "-m",
                "edge.cli",
                "run",
                "--link",
                modem.a,
                "--baud",
                "115200",
                "--rerun",
                "off",
                "--max-frames",
                "30",
                "--set",
                "sim.realtime=false",
                "--set",
                "run.log_json=false",
                "--set",  # what is tested is the line, not this loaded machine's latency
                "targets.latency_budget_ms=10000",
                "--run-dir",
                str(tmp_path / "run"),
            ],
            cwd=REPO,
            capture_output=True,
            text=True,
            timeout=240,
        )
        assert proc.returncode == 0, proc.stderr[-3000:]
        summary = json.loads((tmp_path / "run" / "summary.json").read_text())
        assert summary["targets_sent"] > 0, proc.stdout
        # Every target the daemon reports as sent arrived at the far end of the line.
        assert wait_until(
            lambda: len(sim.received("NUTSEDGE_SPRAY_TARGET")) == summary["targets_sent"],
            timeout_s=10.0,
            poll_s=0.02,
        )
        assert sim.received("HEARTBEAT"), "the daemon's heartbeat never crossed the serial line"


def test_doctor_checks_a_serial_link_at_its_baud(
    modem: NullModem, mavlink_dialect_cache: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from edge.cli import main as nutsedge

    with SimAutopilot(url=modem.b, heartbeat_rate_hz=10, dialect_cache_dir=mavlink_dialect_cache):
        rc = nutsedge(
            [
                "doctor",
                "--set",
                f'link.url="{modem.a}"',
                "--set",
                "link.baud=115200",
                "--set",
                f'run.runs_dir="{tmp_path}"',
                "--link-timeout-s",
                "20",
            ]
        )
    out = capsys.readouterr().out
    assert f"ok   link: {modem.a} at 115200 baud" in out, out
    assert rc == 0, out
