"""``MavLink``: the daemon's MAVLink 2 connection to the autopilot or sprayer.

This module stays over 400 lines on purpose: what ``MavLink`` knows of the autopilot (heartbeat,
restarts, time fix, motion) is written by its reader thread and read by ``health()`` and
``send_target()`` as one snapshot under one lock, so it is kept in one class. The rest is in
modules of its own: the values it takes and gives (``link_types``), pure frame and target
helpers (``frames``), the incoming-frame reader and reject counts (``reader``), and the
COMMAND_LONG / COMMAND_ACK bookkeeping (``commands``); this module re-exports the names its
callers import from it (``__all__``).

One pymavlink connection string picks the transport (``udpout:HOST:PORT``, ``udpin:HOST:PORT``,
``tcp:HOST:PORT``, ``tcpin:HOST:PORT``, a serial device such as ``/dev/ttyACM0`` with ``baud``).
The link speaks as component 191 (MAV_COMP_ID_ONBOARD_COMPUTER) and:

- sends HEARTBEAT at 1 Hz, but only while the daemon keeps confirming that its pipeline is
  healthy (``set_pipeline_healthy(True)`` at least every ``pipeline_healthy_ttl_s``): a hung
  daemon stops heartbeating by itself;
- reads the autopilot's HEARTBEAT; none for ``heartbeat_timeout_s`` makes the link unhealthy,
  refuses every target and drops the time fix (the peer may come back with another time base);
- keeps a TIMESYNC offset estimate (``timesync.py``) so every target carries its capture time
  in the autopilot's time base; without a fix targets are refused and the reason logged;
- notices an autopilot that restarted faster than the heartbeat time-out (its ``time_boot_ms``
  went backwards) and drops the time fix at once, re-syncing before the next target;
- reads ground speed and heading from VFR_HUD, GLOBAL_POSITION_INT and LOCAL_POSITION_NED;
- sends NUTSEDGE_SPRAY_TARGET (``send_target``) and COMMAND_LONG with COMMAND_ACK tracking
  (``send_command_long``, used by ``relay.RelaySprayer``);
- signs every outgoing frame when given a key file, and then rejects and counts incoming frames
  that are unsigned, badly signed or replayed (``rejects()``).

Threading model: ``start()`` opens the connection and starts one reader thread that owns all
parsing and the periodic sends (heartbeat, TIMESYNC, ACK time-outs). The public methods may be
called from any thread: they read snapshots under ``_state_lock`` (the reject counts and the
command outcomes under the locks of ``FrameReader`` and ``CommandTracker``) and send under
``_send_lock`` (pymavlink's sequence number and signing timestamp are not thread-safe). An
unexpected error in the reader thread is kept and makes the link unhealthy for good (fail
closed); ``close()`` stops the thread and closes the connection.
"""

from __future__ import annotations

import contextlib
import logging
import socket
import threading
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType
from typing import Any

from edge.mavlink._pymavlink import mavutil
from edge.mavlink.commands import CommandTracker
from edge.mavlink.dialect import load_dialect
from edge.mavlink.errors import LinkError
from edge.mavlink.frames import UINT32_MAX, invalid_target, motion_from, refusal_key, split_datagram
from edge.mavlink.link_types import (
    TARGET_FLAG_CANCEL,
    TARGET_FLAG_NEW,
    TARGET_FLAG_UPDATE,
    CommandOutcome,
    LinkHealth,
    Motion,
    RejectCounts,
    SendResult,
    SprayTarget,
)
from edge.mavlink.reader import FrameReader
from edge.mavlink.signing import attach_dialect, load_signing_key
from edge.mavlink.timesync import TimeFix, TimesyncEstimator, timesync_sample

log = logging.getLogger(__name__)

MAV_COMP_ID_ONBOARD_COMPUTER = 191
MAV_COMP_ID_AUTOPILOT1 = 1
MAV_TYPE_ONBOARD_CONTROLLER = 18
MAV_AUTOPILOT_INVALID = 8
MAV_STATE_ACTIVE = 4

_UINT64_MAX = 2**64 - 1
_REBOOT_BACKSTEP_MS = 1000
"""time_boot_ms going back by more than this (and not wrapping at 2**32) means the autopilot restarted."""


@dataclass
class _State:
    """Everything the reader thread writes and the callers read (under ``_state_lock``)."""

    autopilot_sysid: int | None = None
    last_heartbeat_ns: int | None = None
    heartbeat_lost_logged: bool = False
    time_fix: TimeFix | None = None
    motion: Motion | None = None
    pipeline_ok_until_ns: int = 0
    thread_error: str | None = None
    last_boot_ms: int | None = None
    reboots: int = 0


class MavLink:
    """The daemon's MAVLink link; see the module docstring. Use ``start()`` / ``close()`` or ``with``."""

    def __init__(
        self,
        *,
        url: str,
        system_id: int = 1,
        component_id: int = MAV_COMP_ID_ONBOARD_COMPUTER,
        target_system: int | None = None,
        target_component: int = MAV_COMP_ID_AUTOPILOT1,
        baud: int = 57600,
        signing_key_path: Path | None = None,
        signing_key: bytes | None = None,
        heartbeat_period_s: float = 1.0,
        heartbeat_timeout_s: float = 3.0,
        pipeline_healthy_ttl_s: float = 3.0,
        timesync_period_s: float = 1.0,
        timesync_max_rtt_s: float = 0.2,
        time_fix_max_age_s: float = 10.0,
        motion_timeout_s: float = 2.0,
        ack_timeout_s: float = 1.0,
        dialect_cache_dir: Path | None = None,
        udp_datagrams: bool = True,
    ) -> None:
        """``udp_datagrams``: on a UDP transport, read the socket in bursts and decode each
        datagram on its own (see ``reader.FrameReader``); False keeps pymavlink's byte-stream
        reader (the comparison in benchmarks/bench_flood.py).

        ``signing_key``: the 32-byte key already read (the daemon reads the file once, for the
        link and the simulated autopilot); else ``signing_key_path`` is read here."""
        if signing_key is not None and signing_key_path is not None:
            raise ValueError("give signing_key or signing_key_path, not both")
        for name, value in [
            ("heartbeat_period_s", heartbeat_period_s),
            ("heartbeat_timeout_s", heartbeat_timeout_s),
            ("pipeline_healthy_ttl_s", pipeline_healthy_ttl_s),
            ("timesync_period_s", timesync_period_s),
            ("timesync_max_rtt_s", timesync_max_rtt_s),
            ("time_fix_max_age_s", time_fix_max_age_s),
            ("motion_timeout_s", motion_timeout_s),
            ("ack_timeout_s", ack_timeout_s),
        ]:
            if not value > 0:
                raise ValueError(f"{name}: must be > 0, got {value}")
        if not (1 <= system_id <= 255 and 1 <= component_id <= 255):
            raise ValueError(f"system_id and component_id must be 1..255, got {system_id}, {component_id}")
        self.url = url
        self.system_id = system_id
        self.component_id = component_id
        self._target_system = target_system
        self._target_component = target_component
        self._baud = baud
        self._key: bytes | None = (
            signing_key if signing_key_path is None else load_signing_key(signing_key_path)
        )
        self._heartbeat_period_ns = int(heartbeat_period_s * 1e9)
        self._heartbeat_timeout_ns = int(heartbeat_timeout_s * 1e9)
        self._heartbeat_timeout_s = heartbeat_timeout_s
        self._pipeline_ttl_ns = int(pipeline_healthy_ttl_s * 1e9)
        self._timesync_period_ns = int(timesync_period_s * 1e9)
        self._motion_timeout_ns = int(motion_timeout_s * 1e9)
        self._estimator = TimesyncEstimator(
            max_rtt_ns=int(timesync_max_rtt_s * 1e9), max_age_ns=int(time_fix_max_age_s * 1e9)
        )
        self._dialect: ModuleType = load_dialect(cache_dir=dialect_cache_dir)
        self._conn: Any = None
        self._udp_datagrams = udp_datagrams
        self._reader: FrameReader | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._state_lock = threading.Lock()
        self._send_lock = threading.Lock()
        self._state = _State()
        self._commands = CommandTracker(ack_timeout_ns=int(ack_timeout_s * 1e9))
        self._timesync_sent: deque[int] = deque(maxlen=16)
        self._timesync_now = False  # the reader thread sends a TIMESYNC request at its next turn
        self._refusals_logged: set[str] = set()

    # ----------------------------------------------------------------- lifecycle

    def start(self) -> MavLink:
        """Open the connection and start the reader thread. Raises ``LinkError`` if it cannot open."""
        if self._thread is not None:
            raise RuntimeError("MavLink.start() called twice")
        try:
            conn = mavutil.mavlink_connection(
                self.url,
                baud=self._baud,
                source_system=self.system_id,
                source_component=self.component_id,
            )
        except Exception as err:  # pymavlink raises bare OSError, ValueError, serial errors...
            raise LinkError(
                f"cannot open MAVLink connection {self.url!r}: {err}",
                "check the connection string (udpout:HOST:PORT, udpin:HOST:PORT, tcp:HOST:PORT, "
                "or a serial device such as /dev/ttyACM0 with link.baud / --baud) and that the port exists "
                "and is free",
            ) from err
        _, sigcheck = attach_dialect(
            conn, self._dialect, system_id=self.system_id, component_id=self.component_id, key=self._key
        )
        self._conn = conn
        self._reader = FrameReader(
            conn,
            url=self.url,
            dialect=self._dialect,
            sigcheck=sigcheck,
            udp_datagrams=self._udp_datagrams,
            stop=self._stop,
            on_message=self._handle,
        )
        self._thread = threading.Thread(target=self._run, name=f"mavlink-{self.url}", daemon=True)
        self._thread.start()
        return self

    def close(self) -> None:
        """Stop the reader thread and close the connection (idempotent)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        if self._conn is not None:
            with contextlib.suppress(OSError):
                self._conn.close()
            self._conn = None
            if self._reader is not None:
                self._reader.detach()
        self._commands.wake()

    def __enter__(self) -> MavLink:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ----------------------------------------------------------------- state the daemon reads

    def set_pipeline_healthy(self, healthy: bool) -> None:
        """True keeps heartbeats going for ``pipeline_healthy_ttl_s``; False stops them now."""
        with self._state_lock:
            self._state.pipeline_ok_until_ns = time.monotonic_ns() + self._pipeline_ttl_ns if healthy else 0

    def health(self) -> LinkHealth:
        """Link health with every reason it is not healthy (heartbeat, time fix, thread, and
        signed frames being rejected while no heartbeat is accepted: a key mismatch)."""
        rejects = self.rejects() if self._key is not None else None
        now = time.monotonic_ns()
        with self._state_lock:
            st = self._state
            reasons: list[str] = []
            if self._thread is None or self._conn is None or self._stop.is_set():
                reasons.append("link not started or closed")
            if st.thread_error is not None:
                reasons.append(f"reader thread failed: {st.thread_error}")
            if st.last_heartbeat_ns is None:
                reasons.append("no autopilot heartbeat yet")
            elif now - st.last_heartbeat_ns > self._heartbeat_timeout_ns:
                age_s = (now - st.last_heartbeat_ns) / 1e9
                reasons.append(
                    f"autopilot heartbeat lost ({age_s:.1f} s ago, timeout {self._heartbeat_timeout_s:g} s)"
                )
            if st.time_fix is None:
                reasons.append("no time fix (TIMESYNC not answered by the autopilot)")
            heard = (
                st.last_heartbeat_ns is not None and now - st.last_heartbeat_ns <= self._heartbeat_timeout_ns
            )
            if rejects is not None and not heard and (rejects.bad_signature or rejects.unsigned):
                reasons.append(
                    f"link frames are being rejected (bad signature {rejects.bad_signature}, "
                    f"unsigned {rejects.unsigned}): signing key mismatch? Both ends need the same "
                    "32-byte key (link.signing_key)"
                )
        return LinkHealth(healthy=not reasons, reasons=tuple(reasons))

    @property
    def healthy(self) -> bool:
        return self.health().healthy

    @property
    def autopilot_reboots(self) -> int:
        """Restarts of the autopilot noticed from its ``time_boot_ms`` going backwards."""
        with self._state_lock:
            return self._state.reboots

    @property
    def autopilot_system_id(self) -> int | None:
        with self._state_lock:
            return self._state.autopilot_sysid

    def time_fix(self) -> TimeFix | None:
        with self._state_lock:
            return self._state.time_fix

    def motion(self) -> Motion | None:
        """The latest ground speed and heading, or None when none came within ``motion_timeout_s``."""
        with self._state_lock:
            motion = self._state.motion
        if motion is None or time.monotonic_ns() - motion.received_local_ns > self._motion_timeout_ns:
            return None
        return motion

    def rejects(self) -> RejectCounts:
        """Incoming frames dropped so far, by cause."""
        reader = self._reader
        return RejectCounts() if reader is None else reader.rejects()

    @property
    def local_port(self) -> int | None:
        """The local port of the link's UDP or TCP socket (what a peer or a test sends to);
        None before ``start()``, after ``close()`` and on a serial port."""
        port = getattr(self._conn, "port", None)
        return int(port.getsockname()[1]) if isinstance(port, socket.socket) else None

    # ----------------------------------------------------------------- sending

    def send_target(self, target: SprayTarget) -> SendResult:
        """Send one NUTSEDGE_SPRAY_TARGET, or refuse it (link unhealthy, pipeline unhealthy, no time fix)."""
        problem = invalid_target(target)
        if problem:
            return self._refuse(f"invalid target {target.target_id}: {problem}")
        health = self.health()
        with self._state_lock:
            pipeline_ok = time.monotonic_ns() < self._state.pipeline_ok_until_ns
            fix = self._state.time_fix
            sysid = self._state.autopilot_sysid
        if not health.healthy:
            return self._refuse("; ".join(health.reasons))
        if not pipeline_ok:
            return self._refuse("pipeline not reported healthy (set_pipeline_healthy)")
        if fix is None or sysid is None:  # the reader thread dropped them after health() was read
            return self._refuse("no time fix (TIMESYNC not answered by the autopilot)")
        capture_usec = fix.to_autopilot_usec(target.captured_local_ns)
        if not 0 <= capture_usec <= _UINT64_MAX:
            return self._refuse(f"capture time {capture_usec} µs is outside the autopilot's time base")
        msg = self._dialect.MAVLink_nutsedge_spray_target_message(
            time_capture_usec=capture_usec,
            target_id=target.target_id,
            x_m=target.x_cart_m,
            y_m=target.y_cart_m,
            radius_m=target.radius_m,
            confidence=target.confidence,
            target_system=self._target_system if self._target_system is not None else sysid,
            target_component=0,
            flags=target.flags,
        )
        self._send(msg)
        self._refusals_logged.clear()
        return SendResult(sent=True, time_capture_usec=capture_usec)

    def send_command_long(
        self, *, command: int, params: tuple[float, ...], target_component: int | None = None
    ) -> int:
        """Send COMMAND_LONG (params padded to 7) to the autopilot; return a ticket for ``wait_command``.

        Raises ``LinkError`` when no autopilot has been heard yet (nobody to address).
        """
        if len(params) > 7:
            raise ValueError(f"COMMAND_LONG takes at most 7 params, got {len(params)}")
        padded = tuple(float(p) for p in params) + (0.0,) * (7 - len(params))
        with self._state_lock:
            sysid = self._state.autopilot_sysid if self._target_system is None else self._target_system
        if sysid is None:
            raise LinkError("no autopilot heard yet to send COMMAND_LONG to", "wait until link.healthy")
        ticket = self._commands.register(command, padded, time.monotonic_ns())
        compid = self._target_component if target_component is None else target_component
        msg = self._dialect.MAVLink_command_long_message(sysid, compid, command, 0, *padded)
        self._send(msg)
        return ticket

    def wait_command(self, ticket: int, timeout_s: float) -> CommandOutcome | None:
        """Block until the ticket's ACK (or its ack time-out) arrives; None if ``timeout_s`` passes first."""
        return self._commands.wait(ticket, timeout_s, self._stop)

    def take_command_outcomes(self) -> list[CommandOutcome]:
        """Every outcome not yet taken (ACKed or timed out), oldest ticket first."""
        return self._commands.take_all()

    def _refuse(self, reason: str) -> SendResult:
        # Each reason is logged once until a target goes out again, not once per target: its
        # key leaves out the numbers (ages, counts, ids) that change from target to target.
        key = refusal_key(reason)
        if key not in self._refusals_logged:
            log.warning("spray target not sent: %s", reason)
            self._refusals_logged.add(key)
        return SendResult(sent=False, reason=reason)

    def _send(self, msg: Any) -> None:
        conn = self._conn
        if conn is None:
            raise LinkError("MAVLink link is not started or closed", "call start() before sending")
        with self._send_lock:
            conn.mav.send(msg)

    # ----------------------------------------------------------------- reader thread

    def _run(self) -> None:
        next_heartbeat_ns = 0
        next_timesync_ns = 0
        try:
            while not self._stop.is_set():
                now = time.monotonic_ns()
                if now >= next_heartbeat_ns:
                    next_heartbeat_ns = now + self._heartbeat_period_ns
                    self._maybe_heartbeat(now)
                if now >= next_timesync_ns or self._timesync_now:
                    self._timesync_now = False
                    with self._state_lock:
                        have_fix = self._state.time_fix is not None
                    # Four times faster until the first fix, so targets can flow soon after start.
                    next_timesync_ns = now + (
                        self._timesync_period_ns if have_fix else self._timesync_period_ns // 4
                    )
                    self._timesync_sent.append(now)
                    self._send(self._dialect.MAVLink_timesync_message(0, now))
                self._housekeeping(now)
                assert self._reader is not None  # start() makes it before the thread
                self._reader.read_available()
        except Exception as err:  # fail closed: the link reports unhealthy from now on
            log.exception("MAVLink reader thread failed")
            with self._state_lock:
                self._state.thread_error = f"{type(err).__name__}: {err}"

    def _maybe_heartbeat(self, now: int) -> None:
        with self._state_lock:
            ok = now < self._state.pipeline_ok_until_ns
        if ok:
            self._send(
                self._dialect.MAVLink_heartbeat_message(
                    MAV_TYPE_ONBOARD_CONTROLLER, MAV_AUTOPILOT_INVALID, 0, 0, MAV_STATE_ACTIVE, 3
                )
            )

    def _housekeeping(self, now: int) -> None:
        with self._state_lock:
            st = self._state
            if (
                st.last_heartbeat_ns is not None
                and now - st.last_heartbeat_ns > self._heartbeat_timeout_ns
                and not st.heartbeat_lost_logged
            ):
                log.warning("autopilot heartbeat lost: targets refused until it returns and time re-syncs")
                st.heartbeat_lost_logged = True
                self._estimator.clear()
            st.time_fix = self._estimator.fix(now)
        self._commands.expire(now)

    def _handle(self, msg: Any) -> None:
        """Every message ``FrameReader`` decoded (not noise, not rejected), in arrival order."""
        mtype = msg.get_type()
        src_sys, src_comp = msg.get_srcSystem(), msg.get_srcComponent()
        if (src_sys, src_comp) == (self.system_id, self.component_id):
            return  # our own frame echoed by a router
        now = time.monotonic_ns()
        if mtype == "HEARTBEAT":
            self._on_heartbeat(msg, src_sys, now)
            return
        with self._state_lock:
            autopilot = self._state.autopilot_sysid
        if autopilot is None or src_sys != autopilot:
            return
        boot_ms = getattr(msg, "time_boot_ms", None)
        if isinstance(boot_ms, int):
            self._on_boot_time(int(boot_ms), mtype)
        if mtype == "TIMESYNC":
            self._on_timesync(msg, now)
        elif mtype == "COMMAND_ACK":
            self._on_ack(msg)
        elif mtype in ("VFR_HUD", "GLOBAL_POSITION_INT", "LOCAL_POSITION_NED"):
            motion = motion_from(msg, now)
            with self._state_lock:
                self._state.motion = motion

    def _on_heartbeat(self, msg: Any, src_sys: int, now: int) -> None:
        if msg.autopilot == MAV_AUTOPILOT_INVALID:
            return  # a GCS, companion or router, not the autopilot
        with self._state_lock:
            st = self._state
            if self._target_system is not None and src_sys != self._target_system:
                return
            if st.autopilot_sysid is None:
                st.autopilot_sysid = src_sys
                log.info("autopilot found: system %d on %s", src_sys, self.url)
            elif src_sys != st.autopilot_sysid:
                return
            if st.heartbeat_lost_logged:
                log.info("autopilot heartbeat back")
            st.last_heartbeat_ns = now
            st.heartbeat_lost_logged = False

    def _on_boot_time(self, boot_ms: int, mtype: str) -> None:
        """An autopilot that restarted within the heartbeat time-out keeps its heartbeat "fresh",
        but its clock started again: drop the time fix (targets wait) and re-sync now."""
        with self._state_lock:
            st = self._state
            last, st.last_boot_ms = st.last_boot_ms, boot_ms
            wrapped = last is not None and last > UINT32_MAX - 60_000 and boot_ms < 60_000
            if last is None or wrapped or last - boot_ms <= _REBOOT_BACKSTEP_MS:
                return
            st.reboots += 1
            self._estimator.clear()
            st.time_fix = None
        self._timesync_now = True
        log.warning(
            "autopilot restarted (%s time_boot_ms %d -> %d): time fix dropped, re-syncing",
            mtype,
            last,
            boot_ms,
        )

    def _on_timesync(self, msg: Any, now: int) -> None:
        if msg.tc1 == 0:  # the autopilot syncing to us: answer with our clock
            self._send(self._dialect.MAVLink_timesync_message(now, msg.ts1))
            return
        if msg.ts1 not in self._timesync_sent:
            return  # not an answer to a request of ours (or a late duplicate)
        self._timesync_sent.remove(msg.ts1)
        sample = timesync_sample(ts1_local_ns=msg.ts1, tc1_remote_ns=msg.tc1, now_local_ns=now)
        with self._state_lock:
            if self._state.heartbeat_lost_logged:
                return  # no time fix while the heartbeat is lost
            self._estimator.add(sample)
            self._state.time_fix = self._estimator.fix(now)

    def _on_ack(self, msg: Any) -> None:
        if getattr(msg, "target_system", 0) not in (0, self.system_id):
            return
        if getattr(msg, "target_component", 0) not in (0, self.component_id):
            return
        entry = self._dialect.enums["MAV_RESULT"].get(msg.result)
        name = entry.name if entry is not None else f"MAV_RESULT {msg.result}"
        self._commands.acknowledge(msg.command, int(msg.result), name)


__all__ = [
    "MAV_COMP_ID_ONBOARD_COMPUTER",
    "TARGET_FLAG_CANCEL",
    "TARGET_FLAG_NEW",
    "TARGET_FLAG_UPDATE",
    "CommandOutcome",
    "LinkHealth",
    "MavLink",
    "Motion",
    "RejectCounts",
    "SendResult",
    "SprayTarget",
    "refusal_key",
    "split_datagram",
]
