"""deploy/nutsedge.service: the settings the daemon relies on, and `systemd-analyze verify` where it exists."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
UNIT = REPO / "deploy" / "nutsedge.service"


def parse_unit(text: str) -> dict[str, dict[str, list[str]]]:
    """systemd's INI dialect: sections, repeatable keys, '#'/';' comments."""
    sections: dict[str, dict[str, list[str]]] = {}
    current: dict[str, list[str]] | None = None
    for raw in text.splitlines():
        line = raw.strip()
        if not line or line[0] in "#;":
            continue
        if line.startswith("[") and line.endswith("]"):
            current = sections.setdefault(line[1:-1], {})
            continue
        assert current is not None, f"setting outside a section: {line!r}"
        key, sep, value = line.partition("=")
        assert sep, f"not KEY=VALUE: {line!r}"
        current.setdefault(key.strip(), []).append(value.strip())
    return sections


def test_unit_has_the_settings_the_daemon_relies_on() -> None:
    unit = parse_unit(UNIT.read_text())
    service = {k: v[-1] for k, v in unit["Service"].items()}
    assert service["Type"] == "notify"
    assert service["NotifyAccess"] == "main"
    assert service["WatchdogSec"] == "5"
    assert service["Restart"] == "on-failure"
    assert float(service["RestartSec"]) > 0
    assert service["User"] == "nutsedge"
    assert service["StateDirectory"] == "nutsedge"
    assert service["WorkingDirectory"] == "/var/lib/nutsedge"
    assert service["ExecStart"] == "/opt/nutsedge/.venv/bin/nutsedge run --config /etc/nutsedge/nutsedge.toml"
    assert service["KillSignal"] == "SIGTERM"
    assert int(service["TimeoutStopSec"]) >= 10  # a Rerun viewer that never answers costs up to 5 s at exit
    assert set(service["SupplementaryGroups"].split()) >= {"video", "dialout"}
    assert service["NoNewPrivileges"] == "yes" and service["ProtectSystem"] == "strict"
    assert "AF_UNIX" in service["RestrictAddressFamilies"]  # the notify socket
    # nothing that would hide the camera or the serial ports
    for hiding in ("PrivateDevices", "DevicePolicy"):
        assert service.get(hiding, "no") in ("no", "auto"), hiding
    assert unit["Install"]["WantedBy"] == ["multi-user.target"]


def test_systemd_analyze_verify(tmp_path: Path) -> None:
    analyze = shutil.which("systemd-analyze")
    if analyze is None:
        pytest.skip("systemd-analyze is not installed here (apt-get install systemd)")
    # verify insists that ExecStart exists: point it at this checkout's entry point
    exe = Path(sys.executable).parent / "nutsedge"
    if not exe.is_file():
        pytest.skip(f"{exe} is absent: install the package (pip install -e .) first")
    copy = tmp_path / "nutsedge.service"
    copy.write_text(UNIT.read_text().replace("/opt/nutsedge/.venv/bin/nutsedge", str(exe)))
    run = subprocess.run([analyze, "verify", str(copy)], capture_output=True, text=True, timeout=60)
    assert run.returncode == 0, run.stdout + run.stderr
    assert "nutsedge.service" not in run.stderr, run.stderr  # no warnings about the unit either
