"""The deploy as deploy/README.md writes it: deploy/cart.toml installed as the config, the unit's
``ExecStart`` line run as systemd would (its working directory, its environment, a notify socket
and a watchdog), and the exit codes its ``RestartPreventExitStatus=`` relies on.
"""

from __future__ import annotations

import json
import os
import shlex
import shutil
import socket
import subprocess
import sys
from pathlib import Path

import pytest
from test_sdnotify_unit import UNIT, parse_unit

from edge.cli import main as nutsedge
from edge.config import load_config

REPO = Path(__file__).resolve().parents[2]
CART_TOML = REPO / "deploy" / "cart.toml"
README = REPO / "deploy" / "README.md"
UNIT_EXE = "/opt/nutsedge/.venv/bin/nutsedge"
UNIT_CONFIG = "/etc/nutsedge/nutsedge.toml"


def service() -> dict[str, str]:
    return {k: v[-1] for k, v in parse_unit(UNIT.read_text())["Service"].items()}


def test_cart_toml_is_what_config_default_writes(capsys: pytest.CaptureFixture[str]) -> None:
    assert nutsedge(["config", "--default"]) == 0
    written = capsys.readouterr().out
    assert CART_TOML.read_text() == written, (
        "deploy/cart.toml is stale: regenerate it with `nutsedge config --default > deploy/cart.toml`"
    )
    assert load_config(CART_TOML) == load_config(None)


def test_the_readme_installs_cart_toml_as_the_units_config() -> None:
    text = README.read_text()
    install = [line for line in text.splitlines() if line.startswith("sudo install") and UNIT_CONFIG in line]
    assert install, f"deploy/README.md installs nothing as {UNIT_CONFIG}"
    assert all("/deploy/cart.toml" in line for line in install), install
    assert UNIT_CONFIG in service()["ExecStart"]


def installed_command(config: Path) -> list[str]:
    """The unit's ExecStart with its two absolute paths moved to this checkout's venv and ``config``."""
    argv = shlex.split(service()["ExecStart"])
    assert argv[0] == UNIT_EXE and UNIT_CONFIG in argv, argv
    exe = Path(sys.executable).parent / "nutsedge"
    assert exe.is_file(), f"{exe} is absent: install the package (pip install -e .) first"
    return [str(exe) if a == UNIT_EXE else str(config) if a == UNIT_CONFIG else a for a in argv]


def run_like_systemd(
    tmp_path: Path, config: Path, *extra: str, timeout_s: float = 240
) -> tuple[subprocess.CompletedProcess[str], list[bytes]]:
    """Run ExecStart in a fresh WorkingDirectory with the unit's Environment=, $NOTIFY_SOCKET and
    $WATCHDOG_USEC (WatchdogSec); returns the process and the datagrams it sent to systemd."""
    unit = service()
    work = tmp_path / "var-lib-nutsedge"
    work.mkdir()
    sock_path = str(tmp_path / "notify.sock")
    listener = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    listener.bind(sock_path)
    listener.setblocking(False)
    env_assignments = dict(a.split("=", 1) for a in shlex.split(unit.get("Environment", "")))
    env = {
        **os.environ,
        **env_assignments,
        "NOTIFY_SOCKET": sock_path,
        "WATCHDOG_USEC": str(int(float(unit["WatchdogSec"]) * 1e6)),
    }
    try:
        proc = subprocess.run(
            [*installed_command(config), *extra],
            cwd=work,
            env=env,
            capture_output=True,
            text=True,
            timeout=timeout_s,
        )
        messages = []
        while True:
            try:
                messages.append(listener.recv(4096))
            except BlockingIOError:
                break
    finally:
        listener.close()
    return proc, messages


def test_exec_start_runs_the_shipped_cart_config(tmp_path: Path) -> None:
    """README step 3 (install deploy/cart.toml), then the unit's ExecStart: it starts, tells systemd
    it is ready, feeds the watchdog, stops cleanly and leaves its run under the WorkingDirectory."""
    etc = tmp_path / "etc-nutsedge"
    etc.mkdir()
    config = etc / "nutsedge.toml"
    shutil.copyfile(CART_TOML, config)
    config.chmod(0o640)
    proc, messages = run_like_systemd(tmp_path, config, "--max-frames", "20", "--set", "sim.realtime=false")
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "stopped: max_frames" in proc.stdout
    assert any(m.startswith(b"READY=1") for m in messages), messages
    assert b"WATCHDOG=1" in messages, messages
    assert any(m.startswith(b"STOPPING=1") for m in messages), messages
    runs = list((tmp_path / "var-lib-nutsedge" / "runs").glob("run-*"))
    assert len(runs) == 1, runs
    summary = json.loads((runs[0] / "summary.json").read_text())
    assert summary["frames"] == 20 and summary["recording"]
    assert (runs[0] / "targets.jsonl").is_file()
    # The logs journald gets: one JSON object a line.
    logs = [json.loads(line) for line in proc.stderr.splitlines() if line.startswith("{")]
    assert any(r.get("event") == "started" for r in logs), proc.stderr[-2000:]


@pytest.mark.parametrize(
    ("name", "setting", "exit_code"),
    [
        # What the README used to copy: a training config.
        ("training config", None, 2),
        ("missing model", 'model.path="/nonexistent/model.onnx"', 3),
        ("unplugged camera", 'camera.source="/dev/nutsedge-no-such-video"', 4),
        ("absent serial autopilot", 'link.url="/dev/nutsedge-no-such-tty"', 4),
    ],
)
def test_exit_codes_the_unit_restarts_on_or_not(
    tmp_path: Path, name: str, setting: str | None, exit_code: int
) -> None:
    config = tmp_path / "nutsedge.toml"
    shutil.copyfile(REPO / "configs" / "edge_shipped.toml" if setting is None else CART_TOML, config)
    extra = [] if setting is None else ["--set", setting]
    proc, messages = run_like_systemd(tmp_path, config, *extra, timeout_s=120)
    assert proc.returncode == exit_code, (name, proc.returncode, proc.stderr[-2000:])
    assert not any(m.startswith(b"READY=1") for m in messages), "reported ready although it failed"
    prevent = {int(c) for c in service()["RestartPreventExitStatus"].split()}
    # A file a person must fix is not restarted every 3 s forever; a device that may come back is.
    assert (exit_code in prevent) == (exit_code in (2, 3)), (name, prevent)
    assert service()["Restart"] == "on-failure"


def test_unit_filters_system_calls() -> None:
    assert service()["SystemCallFilter"] == "@system-service"
