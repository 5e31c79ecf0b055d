"""``MavLink``: the daemon's MAVLink 2 connection to the autopilot or sprayer.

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
called from any thread: they read snapshots under ``_state_lock`` and send under
``_send_lock`` (pymavlink's sequence number and signing timestamp are not thread-safe). An
unexpected error in the reader thread is kept and makes the link unhealthy for good (fail
closed); ``close()`` stops the thread and closes the connection.
"""

from __future__ import annotations

import contextlib
import logging
import math
import re
import select
import socket
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from types import ModuleType
from typing import Any

from edge.mavlink._pymavlink import mavutil
from edge.mavlink.dialect import load_dialect
from edge.mavlink.errors import LinkError
from edge.mavlink.signing import StrictSignatureCheck, attach_dialect, load_signing_key
from edge.mavlink.timesync import TimeFix, TimesyncEstimator, timesync_sample

log = logging.getLogger(__name__)

MAV_COMP_ID_ONBOARD_COMPUTER = 191
MAV_COMP_ID_AUTOPILOT1 = 1
MAV_TYPE_ONBOARD_CONTROLLER = 18
MAV_AUTOPILOT_INVALID = 8
MAV_STATE_ACTIVE = 4
MAV_RESULT_ACCEPTED = 0

TARGET_FLAG_NEW = 1
TARGET_FLAG_UPDATE = 2
TARGET_FLAG_CANCEL = 4
_UINT32_MAX = 2**32 - 1
_UINT64_MAX = 2**64 - 1
MAX_DATAGRAMS_PER_TURN = 4096
"""UDP: datagrams drained from the socket per turn of the reader (then heartbeat, TIMESYNC and
time-outs are served again): the kernel buffer empties in bursts, never one datagram a turn."""
MAX_FRAMES_PER_DATAGRAM = 8
"""UDP: MAVLink frames decoded from one datagram at most (bounded work per datagram)."""
MAX_OTHER_FRAMES_PER_TURN = 1024
"""UDP: frames other than HEARTBEAT and TIMESYNC decoded per turn; the oldest beyond it are discarded."""
PRIORITY_MSG_IDS = frozenset({0, 111})
"""HEARTBEAT and TIMESYNC: always decoded, however many other frames a turn discards."""
UDP_RCVBUF_BYTES = 4 << 20
"""Asked of the kernel for the link's UDP socket (it caps this at net.core.rmem_max)."""
_REBOOT_BACKSTEP_MS = 1000
"""time_boot_ms going back by more than this (and not wrapping at 2**32) means the autopilot restarted."""


@dataclass(frozen=True)
class SprayTarget:
    """One plant to spray, in the cart frame (FRD, metres, origin at the nozzle bar centre).

    ``captured_local_ns`` is ``time.monotonic_ns()`` when the image was captured; the link turns
    it into the autopilot's time base.
    """

    target_id: int
    x_cart_m: float
    y_cart_m: float
    radius_m: float
    confidence: float
    captured_local_ns: int
    flags: int = TARGET_FLAG_NEW


@dataclass(frozen=True)
class SendResult:
    """What became of one target: sent (with its capture time in the autopilot's µs), or refused and why."""

    sent: bool
    reason: str = ""
    time_capture_usec: int | None = None


@dataclass(frozen=True)
class LinkHealth:
    """``healthy`` is True only when ``reasons`` is empty."""

    healthy: bool
    reasons: tuple[str, ...]


@dataclass(frozen=True)
class Motion:
    """The autopilot's latest ground speed (m/s) and heading (degrees from north, None if unknown)."""

    ground_speed_mps: float
    heading_deg: float | None
    source: str
    received_local_ns: int


@dataclass(frozen=True)
class RejectCounts:
    """Incoming frames dropped, by cause, since ``start()``."""

    unsigned: int = 0
    bad_signature: int = 0
    replayed: int = 0
    unknown_message: int = 0
    bad_data: int = 0
    garbage_datagrams: int = 0
    """UDP datagrams (or their tails) that were no MAVLink frame, and frames discarded unread
    beyond the per-turn bound (MAX_OTHER_FRAMES_PER_TURN): noise, dropped before parsing."""

    @property
    def total(self) -> int:
        return (
            self.unsigned
            + self.bad_signature
            + self.replayed
            + self.unknown_message
            + self.bad_data
            + self.garbage_datagrams
        )


@dataclass(frozen=True)
class CommandOutcome:
    """The fate of one COMMAND_LONG: ACKed (``result`` is a MAV_RESULT) or timed out (``result`` None)."""

    ticket: int
    command: int
    params: tuple[float, ...]
    result: int | None
    result_name: str

    @property
    def ok(self) -> bool:
        return self.result == MAV_RESULT_ACCEPTED


@dataclass
class _Pending:
    ticket: int
    command: int
    params: tuple[float, ...]
    sent_ns: int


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
    io_error: str | None = None
    pending: list[_Pending] = field(default_factory=list)
    outcomes: dict[int, CommandOutcome] = field(default_factory=dict)
    unknown_message: int = 0
    bad_data: int = 0
    garbage_datagrams: int = 0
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
        datagram on its own (see ``_read_datagrams``); False keeps pymavlink's byte-stream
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
        self._ack_timeout_ns = int(ack_timeout_s * 1e9)
        self._estimator = TimesyncEstimator(
            max_rtt_ns=int(timesync_max_rtt_s * 1e9), max_age_ns=int(time_fix_max_age_s * 1e9)
        )
        self._dialect: ModuleType = load_dialect(cache_dir=dialect_cache_dir)
        self._conn: Any = None
        self._udp_datagrams = udp_datagrams
        self._udp_sock: socket.socket | None = None
        self._sigcheck: StrictSignatureCheck | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._state_lock = threading.Lock()
        self._send_lock = threading.Lock()
        self._ack_cond = threading.Condition(self._state_lock)
        self._state = _State()
        self._timesync_sent: deque[int] = deque(maxlen=16)
        self._timesync_now = False  # the reader thread sends a TIMESYNC request at its next turn
        self._next_ticket = 1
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
        _, self._sigcheck = attach_dialect(
            conn, self._dialect, system_id=self.system_id, component_id=self.component_id, key=self._key
        )
        self._conn = conn
        if self._udp_datagrams and isinstance(conn, mavutil.mavudp):
            self._udp_sock = conn.port
            with contextlib.suppress(OSError):
                conn.port.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, UDP_RCVBUF_BYTES)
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
        with self._ack_cond:
            self._ack_cond.notify_all()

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
        with self._state_lock:
            unknown, bad = self._state.unknown_message, self._state.bad_data
            garbage = self._state.garbage_datagrams
        conn, sigcheck = self._conn, self._sigcheck  # close() may clear them meanwhile
        if conn is None or sigcheck is None:
            return RejectCounts(unknown_message=unknown, bad_data=bad, garbage_datagrams=garbage)
        signing = conn.mav.signing
        sig = sigcheck.counts
        # pymavlink counts every refused frame in reject_count; the strict check counts the signed ones.
        unsigned = signing.reject_count - sig.bad_signature - sig.replayed
        return RejectCounts(
            unsigned=max(unsigned, 0),
            bad_signature=sig.bad_signature,
            replayed=sig.replayed,
            unknown_message=unknown,
            bad_data=bad,
            garbage_datagrams=garbage,
        )

    # ----------------------------------------------------------------- sending

    def send_target(self, target: SprayTarget) -> SendResult:
        """Send one NUTSEDGE_SPRAY_TARGET, or refuse it (link unhealthy, pipeline unhealthy, no time fix)."""
        problem = _invalid_target(target)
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
        assert fix is not None and sysid is not None  # implied by health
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
            ticket = self._next_ticket
            self._next_ticket += 1
            self._state.pending.append(_Pending(ticket, command, padded, time.monotonic_ns()))
        compid = self._target_component if target_component is None else target_component
        msg = self._dialect.MAVLink_command_long_message(sysid, compid, command, 0, *padded)
        self._send(msg)
        return ticket

    def wait_command(self, ticket: int, timeout_s: float) -> CommandOutcome | None:
        """Block until the ticket's ACK (or its ack time-out) arrives; None if ``timeout_s`` passes first."""
        deadline = time.monotonic() + timeout_s
        with self._ack_cond:
            while ticket not in self._state.outcomes:
                left = deadline - time.monotonic()
                if left <= 0 or self._stop.is_set():
                    return None
                self._ack_cond.wait(left)
            return self._state.outcomes.pop(ticket)

    def take_command_outcomes(self) -> list[CommandOutcome]:
        """Every outcome not yet taken (ACKed or timed out), oldest ticket first."""
        with self._state_lock:
            out = [self._state.outcomes[t] for t in sorted(self._state.outcomes)]
            self._state.outcomes.clear()
        return out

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
                self._read_available()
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
        with self._ack_cond:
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
            expired = [p for p in st.pending if now - p.sent_ns > self._ack_timeout_ns]
            for p in expired:
                st.pending.remove(p)
                st.outcomes[p.ticket] = CommandOutcome(p.ticket, p.command, p.params, None, "no COMMAND_ACK")
            if expired:
                self._ack_cond.notify_all()

    def _read_available(self) -> None:
        if self._udp_sock is not None:
            self._read_datagrams(self._udp_sock)
            return
        conn = self._conn
        try:
            conn.select(0.02)
            for _ in range(256):  # bounded so that a flood cannot starve the heartbeat
                msg = conn.recv_msg()
                if msg is None:
                    break
                self._handle(msg)
            with self._state_lock:
                self._state.io_error = None
        except OSError as err:  # e.g. a serial device unplugged: keep trying, heartbeat loss does the rest
            with self._state_lock:
                if self._state.io_error is None:
                    log.warning("MAVLink read failed on %s: %s", self.url, err)
                self._state.io_error = str(err)
            self._stop.wait(0.1)

    def _read_datagrams(self, sock: socket.socket) -> None:
        """UDP: drain the socket in a burst, split each datagram into whole frames (a frame never
        spans datagrams, so noise in one cannot swallow the next, as a byte stream lets it),
        decode every HEARTBEAT and TIMESYNC and a bounded number of the rest, in arrival order;
        discard and count what is not a frame. pymavlink's reader parsed noise byte by byte into the same
        buffer as genuine frames: ~2 000 junk datagrams/s starved heartbeat and TIMESYNC."""
        try:
            ready, _, _ = select.select([sock], [], [], 0.02)
        except (OSError, ValueError) as err:  # closed under us: close() is on its way
            self._stop.wait(0.05)
            log.debug("MAVLink select failed: %s", err)
            return
        if not ready:
            return
        frames: list[tuple[bytes, Any]] = []  # in arrival order
        others: list[int] = []  # indices of frames that are neither HEARTBEAT nor TIMESYNC
        garbage = 0
        for _ in range(MAX_DATAGRAMS_PER_TURN):
            try:
                data, addr = sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                break
            except OSError as err:  # e.g. ICMP port unreachable on a udpout link: keep reading
                with self._state_lock:
                    if self._state.io_error is None:
                        log.warning("MAVLink read failed on %s: %s", self.url, err)
                    self._state.io_error = str(err)
                break
            split, junk = split_datagram(data, max_frames=MAX_FRAMES_PER_DATAGRAM)
            garbage += junk
            for frame in split:
                if frame_msg_id(frame) not in PRIORITY_MSG_IDS:
                    others.append(len(frames))
                frames.append((frame, addr))
        if len(others) > MAX_OTHER_FRAMES_PER_TURN:
            # Keep every HEARTBEAT and TIMESYNC and the newest others (the oldest are stalest).
            # Arrival order is kept: a signed stream's timestamps must rise frame by frame, so
            # decoding out of order would reject genuine frames as replayed.
            skip = set(others[: len(others) - MAX_OTHER_FRAMES_PER_TURN])
            garbage += len(skip)
            frames = [f for k, f in enumerate(frames) if k not in skip]
        if garbage:
            with self._state_lock:
                self._state.garbage_datagrams += garbage
        mav = self._conn.mav
        mav_error = self._dialect.MAVError
        for frame, addr in frames:
            try:
                msg = mav.decode(bytearray(frame))
            except mav_error as err:
                if "signature" not in str(err).lower():  # those the signing counts count
                    with self._state_lock:
                        self._state.bad_data += 1
                continue
            self._note_peer(addr)
            self._handle(msg)

    def _note_peer(self, addr: Any) -> None:
        """What pymavlink's own UDP read does for a server socket (udpin): answer whoever sent
        a valid frame. Here only senders of valid frames count, not every source of noise."""
        conn = self._conn
        if getattr(conn, "udp_server", False):
            conn.clients.add(addr)
            conn.clients_last_alive[addr] = time.time()
        elif getattr(conn, "broadcast", False):
            conn.last_address = addr

    def _handle(self, msg: Any) -> None:
        mtype = msg.get_type()
        if mtype == "BAD_DATA":
            if "signature" not in str(getattr(msg, "reason", "")).lower():  # those the signing counts count
                with self._state_lock:
                    self._state.bad_data += 1
            return
        if mtype.startswith("UNKNOWN_"):  # not in our dialect: pymavlink skips CRC and signature checks
            with self._state_lock:
                self._state.unknown_message += 1
            return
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
            motion = _motion_from(msg, now)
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
            wrapped = last is not None and last > _UINT32_MAX - 60_000 and boot_ms < 60_000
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
        with self._ack_cond:
            match = next((p for p in self._state.pending if p.command == msg.command), None)
            if match is None:
                return
            self._state.pending.remove(match)
            entry = self._dialect.enums["MAV_RESULT"].get(msg.result)
            name = entry.name if entry is not None else f"MAV_RESULT {msg.result}"
            self._state.outcomes[match.ticket] = CommandOutcome(
                match.ticket, match.command, match.params, int(msg.result), name
            )
            self._ack_cond.notify_all()


def split_datagram(data: bytes, *, max_frames: int) -> tuple[list[bytes], int]:
    """The whole MAVLink 1/2 frames a UDP datagram starts with (at most ``max_frames``), and 1
    when anything else is left over (noise: it is discarded, not searched), else 0."""
    frames: list[bytes] = []
    i, n = 0, len(data)
    while i < n and len(frames) < max_frames:
        magic = data[i]
        if magic == 0xFD and n - i >= 12:
            length = 12 + data[i + 1] + (13 if data[i + 2] & 0x01 else 0)
        elif magic == 0xFE and n - i >= 8:
            length = 8 + data[i + 1]
        else:
            break
        if i + length > n:
            break
        frames.append(data[i : i + length])
        i += length
    return frames, int(i < n)


def frame_msg_id(frame: bytes) -> int:
    """The message id in a MAVLink 2 (24 bits at bytes 7-9) or MAVLink 1 (byte 5) frame."""
    return int.from_bytes(frame[7:10], "little") if frame[0] == 0xFD else frame[5]


def refusal_key(reason: str) -> str:
    """A refusal reason without its numbers: "heartbeat lost (3.2 s ago)" and "(3.4 s ago)" are one."""
    return re.sub(r"[-+]?\d+(\.\d+)?", "#", reason)


def _invalid_target(t: SprayTarget) -> str:
    floats = {
        "x_cart_m": t.x_cart_m,
        "y_cart_m": t.y_cart_m,
        "radius_m": t.radius_m,
        "confidence": t.confidence,
    }
    for name, value in floats.items():
        if not math.isfinite(value):
            return f"{name} is not finite ({value})"
    if not 0 <= t.target_id <= _UINT32_MAX:
        return f"target_id {t.target_id} does not fit uint32"
    if t.radius_m <= 0:
        return f"radius_m must be > 0, got {t.radius_m}"
    if not 0 <= t.confidence <= 1:
        return f"confidence must be in [0, 1], got {t.confidence}"
    if not 0 <= t.flags <= 255:
        return f"flags {t.flags} does not fit uint8"
    return ""


def _motion_from(msg: Any, now: int) -> Motion:
    """Ground speed (m/s) and heading (deg) from VFR_HUD, GLOBAL_POSITION_INT or LOCAL_POSITION_NED."""
    mtype = msg.get_type()
    if mtype == "VFR_HUD":
        return Motion(float(msg.groundspeed), float(msg.heading), mtype, now)
    if mtype == "GLOBAL_POSITION_INT":  # cm/s, heading in cdeg with UINT16_MAX for unknown
        speed = math.hypot(msg.vx, msg.vy) / 100.0
        heading = None if msg.hdg == 65535 else msg.hdg / 100.0
        return Motion(speed, heading, mtype, now)
    speed = math.hypot(msg.vx, msg.vy)  # LOCAL_POSITION_NED, m/s
    heading = math.degrees(math.atan2(msg.vy, msg.vx)) % 360.0 if speed > 0 else None
    return Motion(speed, heading, mtype, now)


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
]
