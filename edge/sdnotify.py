"""The systemd notify protocol (sd_notify(3)) without libsystemd: datagrams to $NOTIFY_SOCKET.

systemd (``Type=notify``) waits for ``READY=1`` before it calls the service started, kills and
restarts it when ``WATCHDOG=1`` does not arrive within ``WatchdogSec`` (it passes that as
$WATCHDOG_USEC, and $WATCHDOG_PID naming the process meant to send it), and shows ``STATUS=``
in ``systemctl status``. ``STOPPING=1`` says a shutdown has begun. Every call is a no-op when
$NOTIFY_SOCKET is unset (not started by systemd), and never raises: a failed send is logged and
returns False (systemd then acts on the missing message, which is the safe side).

The daemon sends ``WATCHDOG=1`` from each pass of its frame loop (``watchdog_if_due``), also while
it reconnects a lost camera, so only a loop that hangs is restarted by systemd.
"""

from __future__ import annotations

import logging
import os
import socket
import time
from collections.abc import Mapping

LOG = logging.getLogger(__name__)


def _address(path: str) -> str | bytes:
    """'@name' is Linux's abstract namespace (a leading NUL byte), anything else a file path."""
    return b"\0" + path[1:].encode() if path.startswith("@") else path


def watchdog_interval_s(env: Mapping[str, str] | None = None, *, pid: int | None = None) -> float | None:
    """WatchdogSec in seconds from $WATCHDOG_USEC, or None when there is no watchdog for this process.

    $WATCHDOG_PID, when set, must be this process (``pid``, default os.getpid()), as in
    sd_watchdog_enabled(3). Malformed values count as no watchdog (and are logged).
    """
    env = os.environ if env is None else env
    usec_text = env.get("WATCHDOG_USEC")
    if not usec_text:
        return None
    pid_text = env.get("WATCHDOG_PID")
    try:
        usec = int(usec_text)
        if pid_text and int(pid_text) != (os.getpid() if pid is None else pid):
            return None
    except ValueError:
        LOG.warning("ignoring malformed WATCHDOG_USEC=%r / WATCHDOG_PID=%r", usec_text, pid_text)
        return None
    return usec / 1e6 if usec > 0 else None


class Notifier:
    """One datagram socket to $NOTIFY_SOCKET, reused for every message.

    ``socket_path`` defaults to $NOTIFY_SOCKET; None (unset) makes every call a no-op returning False.
    """

    def __init__(self, *, socket_path: str | None = None, env: Mapping[str, str] | None = None) -> None:
        env = os.environ if env is None else env
        self.socket_path = socket_path if socket_path is not None else env.get("NOTIFY_SOCKET") or None
        self.watchdog_s = watchdog_interval_s(env)
        self._sock: socket.socket | None = None
        self._last_watchdog = -float("inf")

    @property
    def enabled(self) -> bool:
        return self.socket_path is not None

    def notify(self, *assignments: str) -> bool:
        """Send ``KEY=VALUE`` lines in one datagram (e.g. "READY=1", "STATUS=warming up")."""
        if self.socket_path is None or not assignments:
            return False
        for a in assignments:
            if "=" not in a or "\n" in a:
                raise ValueError(f"sd_notify: expected one KEY=VALUE without newlines, got {a!r}")
        try:
            if self._sock is None:
                self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
                self._sock.connect(_address(self.socket_path))
            self._sock.sendall("\n".join(assignments).encode())
        except OSError as exc:
            LOG.warning("sd_notify to %s failed: %s", self.socket_path, exc)
            self.close()
            return False
        return True

    def ready(self, status: str | None = None) -> bool:
        return self.notify("READY=1", *([f"STATUS={status}"] if status else []))

    def status(self, text: str) -> bool:
        return self.notify(f"STATUS={text}")

    def stopping(self, status: str | None = None) -> bool:
        return self.notify("STOPPING=1", *([f"STATUS={status}"] if status else []))

    def watchdog(self) -> bool:
        self._last_watchdog = time.monotonic()
        return self.notify("WATCHDOG=1")

    def watchdog_if_due(self, now_s: float | None = None) -> bool:
        """Send WATCHDOG=1 when half the watchdog interval has passed since the last one (sd_watchdog_enabled(3)
        recommends pinging at half the interval). Call it from the loop, once a pass."""
        if self.watchdog_s is None or self.socket_path is None:
            return False
        now = time.monotonic() if now_s is None else now_s
        if now - self._last_watchdog < self.watchdog_s / 2:
            return False
        self._last_watchdog = now
        return self.notify("WATCHDOG=1")

    def extend_timeout(self, seconds: float) -> bool:
        """Ask for more time to start or stop (EXTEND_TIMEOUT_USEC), e.g. while the model loads."""
        return self.notify(f"EXTEND_TIMEOUT_USEC={int(seconds * 1e6)}")

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None


def notify(*assignments: str) -> bool:
    """One-shot sd_notify to $NOTIFY_SOCKET (no-op returning False when unset)."""
    n = Notifier()
    try:
        return n.notify(*assignments)
    finally:
        n.close()
