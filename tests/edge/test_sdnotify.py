"""edge.sdnotify against a real AF_UNIX datagram socket (a path one and an abstract one)."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import uuid
from collections.abc import Iterator
from pathlib import Path

import pytest

from edge.sdnotify import Notifier, notify, watchdog_interval_s

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture
def listener(tmp_path: Path) -> Iterator[tuple[str, socket.socket]]:
    path = tmp_path / "notify.sock"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(str(path))
    sock.settimeout(2.0)
    yield str(path), sock
    sock.close()


def test_ready_status_watchdog_stopping_arrive(listener: tuple[str, socket.socket]) -> None:
    path, sock = listener
    n = Notifier(socket_path=path, env={})
    assert n.enabled
    assert n.ready("warming up")
    assert sock.recv(4096) == b"READY=1\nSTATUS=warming up"
    assert n.status("5.0 fps, link up")
    assert sock.recv(4096) == b"STATUS=5.0 fps, link up"
    assert n.watchdog()
    assert sock.recv(4096) == b"WATCHDOG=1"
    assert n.extend_timeout(30)
    assert sock.recv(4096) == b"EXTEND_TIMEOUT_USEC=30000000"
    assert n.stopping()
    assert sock.recv(4096) == b"STOPPING=1"
    n.close()


def test_abstract_namespace_socket() -> None:
    name = f"nutsedge-test-{uuid.uuid4().hex}"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(b"\0" + name.encode())
    sock.settimeout(2.0)
    try:
        assert Notifier(env={"NOTIFY_SOCKET": f"@{name}"}).ready()
        assert sock.recv(4096) == b"READY=1"
    finally:
        sock.close()


def test_unset_socket_is_a_no_op() -> None:
    n = Notifier(env={})
    assert not n.enabled
    assert n.ready() is False and n.watchdog() is False and n.watchdog_if_due() is False


def test_module_notify_reads_the_environment(listener: tuple[str, socket.socket]) -> None:
    path, sock = listener
    script = "import sys; from edge.sdnotify import notify; sys.exit(0 if notify('READY=1') else 1)"
    env = {**os.environ, "NOTIFY_SOCKET": path}
    assert subprocess.run([sys.executable, "-c", script], env=env, cwd=REPO, timeout=30).returncode == 0
    assert sock.recv(4096) == b"READY=1"
    env.pop("NOTIFY_SOCKET")
    assert subprocess.run([sys.executable, "-c", script], env=env, cwd=REPO, timeout=30).returncode == 1


def test_a_vanished_socket_returns_false_without_raising(tmp_path: Path) -> None:
    n = Notifier(socket_path=str(tmp_path / "nobody.sock"), env={})
    assert n.ready() is False
    assert notify() is False


def test_bad_assignments_are_refused(listener: tuple[str, socket.socket]) -> None:
    with pytest.raises(ValueError, match="KEY=VALUE"):
        Notifier(socket_path=listener[0], env={}).notify("READY")
    with pytest.raises(ValueError, match="KEY=VALUE"):
        Notifier(socket_path=listener[0], env={}).notify("STATUS=a\nb")


def test_watchdog_interval_from_the_environment() -> None:
    pid = os.getpid()
    assert watchdog_interval_s({"WATCHDOG_USEC": "5000000"}) == 5.0
    assert watchdog_interval_s({"WATCHDOG_USEC": "5000000", "WATCHDOG_PID": str(pid)}) == 5.0
    assert watchdog_interval_s({"WATCHDOG_USEC": "5000000", "WATCHDOG_PID": str(pid + 1)}) is None
    assert watchdog_interval_s({}) is None
    assert watchdog_interval_s({"WATCHDOG_USEC": "0"}) is None
    assert watchdog_interval_s({"WATCHDOG_USEC": "five"}) is None


def test_watchdog_if_due_pings_at_half_the_interval(listener: tuple[str, socket.socket]) -> None:
    path, sock = listener
    n = Notifier(socket_path=path, env={"WATCHDOG_USEC": "4000000"})
    assert n.watchdog_s == 4.0
    sent = [n.watchdog_if_due(t) for t in (100.0, 101.0, 101.9, 102.0, 103.0, 104.1)]
    assert sent == [True, False, False, True, False, True]
    sock.settimeout(0.5)
    assert [sock.recv(64) for _ in range(3)] == [b"WATCHDOG=1"] * 3
    with pytest.raises(TimeoutError):
        sock.recv(64)
