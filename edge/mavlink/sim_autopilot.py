"""A small simulated autopilot: a real MAVLink 2 peer over pymavlink, for tests and ``nutsedge run``.

It sends HEARTBEAT (an ArduPilot rover) at ``heartbeat_rate_hz`` (1 Hz), VFR_HUD and LOCAL_POSITION_NED at
``motion_rate_hz`` for a cart driving north at ``ground_speed_mps``, answers TIMESYNC with its
own time since "boot" in ns, ACKs every COMMAND_LONG with ``ack_result`` and records every
message it receives as a dict (``received()``), so a test or a scoring sprayer can read what
arrived. Optional signing with the same key file as the link.

Run it in a thread (``SimAutopilot(...).start()``, ``close()``) or as a process::

    python -m edge.mavlink.sim_autopilot --url udpin:127.0.0.1:14550 --speed 0.5

which prints each received message as one JSON line.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
import time
from collections import deque
from pathlib import Path
from types import FrameType
from typing import Any

from edge.mavlink._pymavlink import mavutil
from edge.mavlink.dialect import load_dialect
from edge.mavlink.signing import StrictSignatureCheck, attach_dialect, load_signing_key

MAV_TYPE_GROUND_ROVER = 10
MAV_AUTOPILOT_ARDUPILOTMEGA = 3
MAV_STATE_ACTIVE = 4
MAV_RESULT_ACCEPTED = 0
KEEP_RECEIVED = 20_000
"""Messages the simulator keeps for ``received`` (the newest; ~8 MB at most)."""
KEEP_SENT_RAW = 10_000
"""Frames it keeps for ``sent_raw`` (the first: replay tests)."""


class SimAutopilot:
    """See the module docstring. Attributes ``ground_speed_mps``, ``ack_result``, ``send_heartbeat``
    and ``answer_timesync`` may be changed while it runs (plain attribute writes are atomic)."""

    def __init__(
        self,
        *,
        url: str = "udpin:127.0.0.1:0",
        system_id: int = 1,
        component_id: int = 1,
        ground_speed_mps: float = 0.5,
        heading_deg: float = 0.0,
        motion_rate_hz: float = 10.0,
        heartbeat_rate_hz: float = 1.0,
        ack_result: int = MAV_RESULT_ACCEPTED,
        signing_key: bytes | None = None,
        dialect_cache_dir: Path | None = None,
    ) -> None:
        self.url = url
        self.system_id = system_id
        self.component_id = component_id
        self.ground_speed_mps = ground_speed_mps
        self.heading_deg = heading_deg
        self.ack_result = ack_result
        self.send_heartbeat = True
        self.answer_timesync = True
        self._motion_period_s = 1.0 / motion_rate_hz
        self._heartbeat_period_s = 1.0 / heartbeat_rate_hz
        self._key = signing_key
        self._dialect = load_dialect(cache_dir=dialect_cache_dir)
        self._conn: Any = None
        self._mav: Any = None
        self.sigcheck: StrictSignatureCheck | None = None
        self._boot_ns = time.monotonic_ns()
        self._lock = threading.Lock()
        # The newest KEEP_RECEIVED messages (and the first KEEP_SENT_RAW frames sent): a daemon
        # soaking on the simulator for hours must not grow with its inbox (~400 B a message).
        self._received: deque[dict[str, Any]] = deque(maxlen=KEEP_RECEIVED)
        self._received_total = 0
        self._sent_raw: list[tuple[str, bytes]] = []
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._x_north_m = 0.0
        self.error: str | None = None

    # ----------------------------------------------------------------- lifecycle

    def start(self) -> SimAutopilot:
        conn = mavutil.mavlink_connection(
            self.url, source_system=self.system_id, source_component=self.component_id
        )
        mav, self.sigcheck = attach_dialect(
            conn, self._dialect, system_id=self.system_id, component_id=self.component_id, key=self._key
        )
        self._conn, self._mav = conn, mav
        self._thread = threading.Thread(target=self._run, name="sim-autopilot", daemon=True)
        self._thread.start()
        return self

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        if self._conn is not None:
            self._conn.close()
            self._conn = None

    def __enter__(self) -> SimAutopilot:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def port(self) -> int:
        """The UDP/TCP port it listens on (useful with ``udpin:127.0.0.1:0``)."""
        return int(self._conn.port.getsockname()[1])

    @property
    def peer_url(self) -> str:
        """The connection string a link uses to reach this simulator over UDP."""
        return f"udpout:127.0.0.1:{self.port}"

    # ----------------------------------------------------------------- what tests read

    def time_boot_ns(self) -> int:
        """This autopilot's clock: ns since it started (never 0, TIMESYNC's 'request' marker)."""
        return time.monotonic_ns() - self._boot_ns + 1

    def received(self, mtype: str | None = None) -> list[dict[str, Any]]:
        """Copies of the messages received (all, or of one type; the newest ``KEEP_RECEIVED``),
        oldest first."""
        with self._lock:
            return [dict(m) for m in self._received if mtype is None or m["mavpackettype"] == mtype]

    def received_since(self, count: int) -> tuple[list[dict[str, Any]], int]:
        """The messages received after the first ``count`` ever (those still kept), and how many
        have been received in all (pass it back next time)."""
        with self._lock:
            total = self._received_total
            new = min(total - count, len(self._received))
            kept = list(self._received)
            return [dict(m) for m in kept[len(kept) - new :]] if new > 0 else [], total

    def wait_for(self, mtype: str, count: int = 1, timeout_s: float = 5.0) -> list[dict[str, Any]]:
        """Wait until ``count`` messages of ``mtype`` arrived (or the time-out); return those there are."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            got = self.received(mtype)
            if len(got) >= count:
                return got
            time.sleep(0.01)
        return self.received(mtype)

    def sent_raw(self, mtype: str) -> list[bytes]:
        """The raw frames (signed if signing) this simulator sent of one type, for replay tests."""
        with self._lock:
            return [raw for t, raw in self._sent_raw if t == mtype]

    def send_raw(self, frame: bytes) -> None:
        """Write raw bytes to the peer (forged, replayed or unsigned frames in tests)."""
        with self._lock:
            self._conn.write(frame)

    # ----------------------------------------------------------------- thread

    def _send(self, msg: Any) -> None:
        with self._lock:
            self._mav.send(msg)
            if len(self._sent_raw) < KEEP_SENT_RAW:
                self._sent_raw.append((msg.get_type(), bytes(msg.get_msgbuf())))

    def _motion_sample(self) -> tuple[float, float]:
        """(ground speed m/s, distance driven north m) to report now; a subclass that owns the
        cart's motion (the scoring sprayer) overrides this."""
        self._x_north_m += self.ground_speed_mps * self._motion_period_s
        return self.ground_speed_mps, self._x_north_m

    def _run(self) -> None:
        d = self._dialect
        next_hb = next_motion = 0.0
        self._x_north_m = 0.0
        try:
            while not self._stop.is_set():
                now = time.monotonic()
                if now >= next_hb:
                    next_hb = now + self._heartbeat_period_s
                    if self.send_heartbeat:
                        self._send(
                            d.MAVLink_heartbeat_message(
                                MAV_TYPE_GROUND_ROVER, MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, MAV_STATE_ACTIVE, 3
                            )
                        )
                if now >= next_motion:
                    next_motion = now + self._motion_period_s
                    speed, x_north_m = self._motion_sample()
                    boot_ms = (self.time_boot_ns() // 1_000_000) & 0xFFFFFFFF
                    self._send(
                        d.MAVLink_vfr_hud_message(0.0, speed, int(self.heading_deg) % 360, 0, 0.0, 0.0)
                    )
                    self._send(
                        d.MAVLink_local_position_ned_message(boot_ms, x_north_m, 0.0, 0.0, speed, 0.0, 0.0)
                    )
                self._conn.select(0.02)
                for _ in range(256):
                    msg = self._conn.recv_msg()
                    if msg is None:
                        break
                    self._handle(msg)
        except Exception as err:  # kept for the test to see; the peer just goes silent
            self.error = f"{type(err).__name__}: {err}"

    def _handle(self, msg: Any) -> None:
        mtype = msg.get_type()
        if mtype == "BAD_DATA" or mtype.startswith("UNKNOWN_"):
            return
        record = msg.to_dict()
        record["src_system"] = msg.get_srcSystem()
        record["src_component"] = msg.get_srcComponent()
        record["signed"] = bool(msg.get_signed())
        record["received_boot_ns"] = self.time_boot_ns()
        with self._lock:
            self._received.append(record)
            self._received_total += 1
        d = self._dialect
        if mtype == "TIMESYNC" and msg.tc1 == 0 and self.answer_timesync:
            self._send(d.MAVLink_timesync_message(self.time_boot_ns(), msg.ts1))
        elif mtype == "COMMAND_LONG":
            self._send(
                d.MAVLink_command_ack_message(
                    msg.command, self.ack_result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
                )
            )


def main(argv: list[str]) -> int:
    """Run the simulator as a process until SIGINT/SIGTERM, printing received messages as JSON lines."""
    p = argparse.ArgumentParser(
        prog="python -m edge.mavlink.sim_autopilot", description=__doc__.split("\n")[0]
    )
    p.add_argument("--url", default="udpin:127.0.0.1:14550", help="pymavlink connection string to listen on")
    p.add_argument("--system-id", type=int, default=1)
    p.add_argument("--speed", type=float, default=0.5, help="ground speed, m/s")
    p.add_argument("--key", type=Path, default=None, help="32-byte signing key file (chmod 600)")
    args = p.parse_args(argv)
    key = None if args.key is None else load_signing_key(args.key)
    stop = threading.Event()

    def _on_signal(signum: int, frame: FrameType | None) -> None:
        stop.set()

    signal.signal(signal.SIGTERM, _on_signal)
    signal.signal(signal.SIGINT, _on_signal)
    sim = SimAutopilot(url=args.url, system_id=args.system_id, ground_speed_mps=args.speed, signing_key=key)
    printed = 0
    with sim:
        print(f"sim autopilot listening on {args.url} (port {sim.port})", file=sys.stderr, flush=True)
        while not stop.wait(0.1):
            got, printed = sim.received_since(printed)
            for record in got:
                print(json.dumps(record, default=str), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
