"""Target journal (DESIGN.md): JSON lines, one per target event, durable before it is acknowledged.

The promise: a process killed with SIGKILL (or a power cut) loses no target it had reported
as sent. Every ``record`` returns only after one ``write`` of its lines and an ``fsync``
(group commit: one fsync for all the lines of a call), so a line the caller was told about is
on disk. Two orderings keep the promise; the daemon uses the stronger one (write-ahead):

    write-ahead (edge/daemon.py)              send-then-journal (one fsync fewer)
    1. ``intent(...)``   durable              1. send the frame's targets over MAVLink
    2. send over MAVLink                      2. ``record([sent, sent, ...])``  durable
    3. ``sent(...)``     durable              3. report them as sent (logs, Rerun, stdout)
    4. report it as sent

Write-ahead: a kill between 1 and 3 leaves an ``intent`` with no ``sent``/``dropped``/
``cancelled`` for the same target; ``read_journal`` lists those as ``unresolved`` (the target
may or may not be on the wire — it was never reported as sent). Send-then-journal: a kill
between 1 and 2 leaves a target sent but not journalled, equally never reported.
A kill inside a ``record`` can leave a torn last line, which ``read_journal`` tolerates and
reports, and which ``TargetJournal`` cuts off when it reopens the file (those lines were never
acknowledged). Without fsync a SIGKILL still loses nothing (the kernel keeps written pages) but a
power cut may; so ``fsync=True`` is the default; its cost is in benchmarks/bench_recording.py.

Line fields: ``seq`` (0, 1, ... per file), ``t_wall`` (ISO 8601 UTC, µs), ``t_mono_ns``
(time.monotonic_ns), ``event`` ("intent" | "sent" | "dropped" | "cancelled"), ``target_id``,
``reason`` (why dropped or cancelled; null otherwise), ``x_cart_m``, ``y_cart_m`` (cart frame
FRD, m), ``radius_m``, ``confidence``, ``frame_index``, ``capture_time_usec`` (null when not
known), plus any extra fields (e.g. ``update``).
"""

from __future__ import annotations

import datetime as dt
import json
import logging
import math
import os
import threading
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

LOG = logging.getLogger(__name__)

JournalEvent = Literal["intent", "sent", "dropped", "cancelled"]
EVENTS: tuple[JournalEvent, ...] = ("intent", "sent", "dropped", "cancelled")
_FINAL: frozenset[str] = frozenset({"sent", "dropped", "cancelled"})
_RESERVED = frozenset(
    {
        "seq",
        "t_wall",
        "t_mono_ns",
        "event",
        "target_id",
        "reason",
        "x_cart_m",
        "y_cart_m",
        "radius_m",
        "confidence",
        "frame_index",
        "capture_time_usec",
    }
)


class JournalError(RuntimeError):
    """The journal cannot be written or read; the message names the file and what to do."""


@dataclass(frozen=True, kw_only=True)
class JournalEntry:
    """One target event. Positions in the cart frame (FRD: x forward, y right), metres."""

    event: JournalEvent
    target_id: int
    x_cart_m: float
    y_cart_m: float
    radius_m: float
    confidence: float
    frame_index: int
    capture_time_usec: int | None = None
    reason: str | None = None
    extra: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.event not in EVENTS:
            raise ValueError(f"event: must be one of {EVENTS}, got {self.event!r}")
        if self.event in ("dropped", "cancelled") and not self.reason:
            raise ValueError(f"reason: a {self.event!r} target needs a reason (target {self.target_id})")
        clash = _RESERVED.intersection(self.extra)
        if clash:
            raise ValueError(f"extra: {sorted(clash)} are journal fields, not extras")


def _json_number(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def entry_line(entry: JournalEntry, *, seq: int, t_wall_ns: int, t_mono_ns: int) -> bytes:
    """The JSON line (with its newline) of one entry."""
    wall = dt.datetime.fromtimestamp(t_wall_ns / 1e9, tz=dt.UTC).isoformat(timespec="microseconds")
    obj: dict[str, Any] = {
        "seq": seq,
        "t_wall": wall,
        "t_mono_ns": t_mono_ns,
        "event": entry.event,
        "target_id": int(entry.target_id),
        "reason": entry.reason,
        "x_cart_m": _json_number(entry.x_cart_m),
        "y_cart_m": _json_number(entry.y_cart_m),
        "radius_m": _json_number(entry.radius_m),
        "confidence": _json_number(entry.confidence),
        "frame_index": int(entry.frame_index),
        "capture_time_usec": None if entry.capture_time_usec is None else int(entry.capture_time_usec),
        **entry.extra,
    }
    return (json.dumps(obj, separators=(",", ":"), default=str) + "\n").encode()


def _cut_torn_tail(fd: int, path: Path) -> tuple[int, bytes]:
    """Truncate an unfinished last line (a kill mid-write); return (lines kept, bytes cut)."""
    size = os.fstat(fd).st_size
    if size == 0:
        return 0, b""
    data = os.pread(fd, size, 0)
    end = data.rfind(b"\n") + 1
    torn = data[end:]
    if torn:
        os.ftruncate(fd, end)
        os.fsync(fd)
        LOG.warning(
            "target journal %s ended in an unfinished line (%d bytes, a kill mid-write); cut it off: %r",
            path,
            len(torn),
            torn[:200],
        )
    return data[:end].count(b"\n"), torn


_ENTRY_FIELDS = (
    "target_id",
    "x_cart_m",
    "y_cart_m",
    "radius_m",
    "confidence",
    "frame_index",
    "capture_time_usec",
)


class TargetJournal:
    """Append-only, durable JSON-lines journal of spray targets (see the module doc for the ordering).

    ``record`` is thread-safe and returns only when the lines are written (and fsync'ed when
    ``fsync``). Raises ``JournalError`` when the disk refuses: the daemon must then stop
    spraying (fail closed), because it could no longer keep its promise.
    """

    def __init__(self, path: str | Path, *, fsync: bool = True) -> None:
        self.path = Path(path)
        self.fsync = fsync
        self._lock = threading.Lock()
        self._failed: str | None = None
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            existed = self.path.exists()
            self._fd: int | None = os.open(self.path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o640)
            rd = os.open(self.path, os.O_RDWR)
            try:
                self._seq, self.recovered_torn_bytes = _cut_torn_tail(rd, self.path)
            finally:
                os.close(rd)
            if not existed and fsync:  # make the new file's directory entry durable too
                dfd = os.open(self.path.parent, os.O_RDONLY)
                try:
                    os.fsync(dfd)
                finally:
                    os.close(dfd)
        except OSError as exc:
            raise JournalError(
                f"target journal {self.path}: cannot open for appending ({exc}); "
                "check the state directory exists and is writable by the daemon's user"
            ) from exc

    @property
    def lines_written(self) -> int:
        return self._seq

    def record(self, entries: Sequence[JournalEntry]) -> int:
        """Write all ``entries`` in one write and one fsync (group commit); return how many."""
        if not entries:
            return 0
        with self._lock:
            if self._fd is None:
                raise JournalError(f"target journal {self.path}: already closed")
            wall, mono = time.time_ns(), time.monotonic_ns()
            blob = b"".join(
                entry_line(e, seq=self._seq + i, t_wall_ns=wall, t_mono_ns=mono)
                for i, e in enumerate(entries)
            )
            if self._failed is not None:
                raise JournalError(f"target journal {self.path}: an earlier write failed ({self._failed})")
            size_before = -1
            try:
                size_before = os.fstat(self._fd).st_size
                view = memoryview(blob)
                while view:
                    n = os.write(self._fd, view)
                    view = view[n:]
                if self.fsync:
                    os.fsync(self._fd)
            except OSError as exc:
                self._failed = str(exc)
                self._cut_back(size_before)
                raise JournalError(
                    f"target journal {self.path}: write failed ({exc}); stop spraying: "
                    "targets can no longer be journalled (disk full or removed?)"
                ) from exc
            self._seq += len(entries)
            return len(entries)

    def _cut_back(self, size_bytes: int) -> None:
        """After a failed write: cut what part of it landed, so the file ends on a whole line
        (those lines were never acknowledged); best effort, the disk may refuse this too."""
        if size_bytes < 0 or self._fd is None:
            return
        try:
            os.ftruncate(self._fd, size_bytes)
            os.fsync(self._fd)
        except OSError as exc:
            LOG.error("target journal %s: cannot cut the failed write back (%s)", self.path, exc)

    def _one(self, event: JournalEvent, reason: str | None, fields: dict[str, Any]) -> None:
        known = {k: fields.pop(k) for k in _ENTRY_FIELDS if k in fields}
        self.record([JournalEntry(event=event, reason=reason, extra=fields, **known)])

    def intent(self, **fields: Any) -> None:
        """Durably note a target about to be sent (write-ahead); unknown keywords become extra fields."""
        self._one("intent", None, fields)

    def sent(self, **fields: Any) -> None:
        """Durably note a target sent; only then may the caller report it as sent."""
        self._one("sent", None, fields)

    def dropped(self, *, reason: str, **fields: Any) -> None:
        self._one("dropped", reason, fields)

    def cancelled(self, *, reason: str, **fields: Any) -> None:
        self._one("cancelled", reason, fields)

    def close(self) -> None:
        with self._lock:
            if self._fd is None:
                return
            try:
                if self.fsync:
                    os.fsync(self._fd)
            except OSError as exc:
                raise JournalError(f"target journal {self.path}: final fsync failed ({exc})") from exc
            finally:
                os.close(self._fd)
                self._fd = None

    def __enter__(self) -> TargetJournal:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


@dataclass(frozen=True, kw_only=True)
class JournalContents:
    """What ``read_journal`` found: the complete lines, and the unfinished last line if any."""

    entries: list[dict[str, Any]]
    torn_tail: bytes = b""

    @property
    def torn(self) -> bool:
        return bool(self.torn_tail)

    def target_ids(self, event: JournalEvent = "sent") -> list[int]:
        return [int(e["target_id"]) for e in self.entries if e.get("event") == event]

    @property
    def unresolved(self) -> list[dict[str, Any]]:
        """``intent`` lines not followed by a sent / dropped / cancelled line of the same target
        (the process died between them: the target may or may not have been sent)."""
        open_intents: dict[int, dict[str, Any]] = {}
        for e in self.entries:
            tid = int(e.get("target_id", -1))
            if e.get("event") == "intent":
                open_intents[tid] = e
            elif e.get("event") in _FINAL:
                open_intents.pop(tid, None)
        return list(open_intents.values())


def read_journal(path: str | Path) -> JournalContents:
    """Read a journal. A torn last line (no newline, or not JSON) is returned in ``torn_tail``;
    a bad line anywhere else raises ``JournalError`` (the file was edited or the disk is failing)."""
    p = Path(path)
    try:
        data = p.read_bytes()
    except OSError as exc:
        raise JournalError(f"target journal {p}: cannot read ({exc})") from exc
    lines = data.split(b"\n")
    last = lines.pop()  # b"" when the file ends in a newline
    entries: list[dict[str, Any]] = []
    torn = last
    for number, raw in enumerate(lines, start=1):
        try:
            obj = json.loads(raw)
            if not isinstance(obj, dict):
                raise ValueError("not a JSON object")
        except ValueError as exc:
            if number == len(lines) and not last:
                torn = raw  # a complete-looking last line that does not parse is torn too
                break
            raise JournalError(f"target journal {p}: line {number} is not a JSON object ({exc})") from exc
        entries.append(obj)
    return JournalContents(entries=entries, torn_tail=torn)
