"""``FrameReader``: the incoming half of ``MavLink``'s connection, and the count of what it drops.

Run by the link's reader thread, one turn at a time (``read_available``). On a UDP transport it
drains the socket in bursts and splits each datagram into whole frames itself (see
``_read_datagrams``); on any other (TCP, serial, or UDP with ``udp_datagrams=False``) it reads
pymavlink's byte stream. Frames that are noise, that do not decode, that are not in the dialect
(``UNKNOWN_*``: pymavlink skips their CRC and signature checks) are dropped and counted; signing
rejects are counted by pymavlink and ``signing.StrictSignatureCheck``; ``rejects()`` adds them up.
Every other message goes to ``on_message``.
"""

from __future__ import annotations

import contextlib
import logging
import select
import socket
import threading
import time
from collections.abc import Callable
from types import ModuleType
from typing import Any

from edge.mavlink._pymavlink import mavutil
from edge.mavlink.frames import frame_msg_id, split_datagram
from edge.mavlink.link_types import RejectCounts
from edge.mavlink.signing import StrictSignatureCheck

log = logging.getLogger("edge.mavlink.link")  # the link's logger: one name for all of its log lines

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


class FrameReader:
    """Reads one open pymavlink connection; see the module docstring.

    ``sigcheck`` is the strict signature check ``signing.attach_dialect`` installed (None when
    unsigned); ``stop`` is the link's stop event (waited on after a read error).
    """

    def __init__(
        self,
        conn: Any,
        *,
        url: str,
        dialect: ModuleType,
        sigcheck: StrictSignatureCheck | None,
        udp_datagrams: bool,
        stop: threading.Event,
        on_message: Callable[[Any], None],
    ) -> None:
        self._conn: Any = conn
        self._url = url
        self._mav_error = dialect.MAVError
        self._sigcheck = sigcheck
        self._stop = stop
        self._on_message = on_message
        self._lock = threading.Lock()
        self._unknown_message = 0
        self._bad_data = 0
        self._garbage_datagrams = 0
        self._io_error: str | None = None
        self._udp_sock: socket.socket | None = None
        if udp_datagrams and isinstance(conn, mavutil.mavudp):
            self._udp_sock = conn.port
            with contextlib.suppress(OSError):
                conn.port.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, UDP_RCVBUF_BYTES)

    def detach(self) -> None:
        """The link closed the connection: stop reading it; ``rejects()`` keeps this reader's own counts."""
        self._conn = None

    def rejects(self) -> RejectCounts:
        """Incoming frames dropped so far, by cause (the signing ones only while attached)."""
        with self._lock:
            unknown, bad, garbage = self._unknown_message, self._bad_data, self._garbage_datagrams
        conn, sigcheck = self._conn, self._sigcheck  # detach() may clear the connection meanwhile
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

    def read_available(self) -> None:
        """One turn: read what has arrived (waiting up to 20 ms for it), bounded so that a flood
        cannot starve the heartbeat and TIMESYNC the reader thread sends between turns."""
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
                self._deliver(msg)
            with self._lock:
                self._io_error = None
        except OSError as err:  # e.g. a serial device unplugged: keep trying, heartbeat loss does the rest
            self._note_io_error(err)
            self._stop.wait(0.1)

    def _note_io_error(self, err: OSError) -> None:
        with self._lock:
            if self._io_error is None:
                log.warning("MAVLink read failed on %s: %s", self._url, err)
            self._io_error = str(err)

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
                self._note_io_error(err)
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
            with self._lock:
                self._garbage_datagrams += garbage
        mav = self._conn.mav
        for frame, addr in frames:
            try:
                msg = mav.decode(bytearray(frame))
            except self._mav_error as err:
                if "signature" not in str(err).lower():  # those the signing counts count
                    with self._lock:
                        self._bad_data += 1
                continue
            self._note_peer(addr)
            self._deliver(msg)

    def _note_peer(self, addr: Any) -> None:
        """What pymavlink's own UDP read does for a server socket (udpin): answer whoever sent
        a valid frame. Here only senders of valid frames count, not every source of noise."""
        conn = self._conn
        if getattr(conn, "udp_server", False):
            conn.clients.add(addr)
            conn.clients_last_alive[addr] = time.time()
        elif getattr(conn, "broadcast", False):
            conn.last_address = addr

    def _deliver(self, msg: Any) -> None:
        mtype = msg.get_type()
        if mtype == "BAD_DATA":
            if "signature" not in str(getattr(msg, "reason", "")).lower():  # those the signing counts count
                with self._lock:
                    self._bad_data += 1
            return
        if mtype.startswith("UNKNOWN_"):  # not in our dialect: pymavlink skips CRC and signature checks
            with self._lock:
                self._unknown_message += 1
            return
        self._on_message(msg)
