"""The values ``MavLink`` (``link.py``) takes and gives: targets out, results, health, motion, counts.

Frozen dataclasses and the flag constants of NUTSEDGE_SPRAY_TARGET (``nutsedge.xml``); no I/O,
so callers (the daemon, ``relay.RelaySprayer``, tests) can build and read them without a link.
"""

from __future__ import annotations

from dataclasses import dataclass

MAV_RESULT_ACCEPTED = 0

TARGET_FLAG_NEW = 1
TARGET_FLAG_UPDATE = 2
TARGET_FLAG_CANCEL = 4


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
    beyond the per-turn bound (reader.MAX_OTHER_FRAMES_PER_TURN): noise, dropped before parsing."""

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
