"""COMMAND_LONG bookkeeping for ``MavLink.send_command_long``: tickets, ACKs, ack time-outs.

Each command sent gets a ticket and waits in ``pending`` until the autopilot's COMMAND_ACK for
its command id arrives (oldest pending first: ACKs carry no sequence number) or ``ack_timeout_ns``
passes; either way its ``CommandOutcome`` is kept until a caller takes it (``wait`` for one ticket,
``take_all`` for every one). The link's reader thread calls ``acknowledge`` and ``expire``; callers
of the link may call the rest from any thread (one condition variable guards everything).
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass

from edge.mavlink.link_types import CommandOutcome


@dataclass
class _Pending:
    ticket: int
    command: int
    params: tuple[float, ...]
    sent_ns: int


class CommandTracker:
    """Pending COMMAND_LONGs and their outcomes; see the module docstring."""

    def __init__(self, *, ack_timeout_ns: int) -> None:
        self._ack_timeout_ns = ack_timeout_ns
        self._cond = threading.Condition()
        self._pending: list[_Pending] = []
        self._outcomes: dict[int, CommandOutcome] = {}
        self._next_ticket = 1

    def register(self, command: int, params: tuple[float, ...], sent_ns: int) -> int:
        """A new ticket for a command about to be sent (``sent_ns``: ``time.monotonic_ns()``)."""
        with self._cond:
            ticket = self._next_ticket
            self._next_ticket += 1
            self._pending.append(_Pending(ticket, command, params, sent_ns))
        return ticket

    def acknowledge(self, command: int, result: int, result_name: str) -> None:
        """A COMMAND_ACK for ``command`` (``result`` a MAV_RESULT): settles the oldest such pending one."""
        with self._cond:
            match = next((p for p in self._pending if p.command == command), None)
            if match is None:
                return
            self._pending.remove(match)
            self._outcomes[match.ticket] = CommandOutcome(
                match.ticket, match.command, match.params, result, result_name
            )
            self._cond.notify_all()

    def expire(self, now_ns: int) -> None:
        """Settle every command pending longer than the ack time-out as "no COMMAND_ACK"."""
        with self._cond:
            expired = [p for p in self._pending if now_ns - p.sent_ns > self._ack_timeout_ns]
            for p in expired:
                self._pending.remove(p)
                self._outcomes[p.ticket] = CommandOutcome(
                    p.ticket, p.command, p.params, None, "no COMMAND_ACK"
                )
            if expired:
                self._cond.notify_all()

    def wait(self, ticket: int, timeout_s: float, stopped: threading.Event) -> CommandOutcome | None:
        """Block until the ticket's outcome is in; None if ``timeout_s`` passes or ``stopped`` is set first."""
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while ticket not in self._outcomes:
                left = deadline - time.monotonic()
                if left <= 0 or stopped.is_set():
                    return None
                self._cond.wait(left)
            return self._outcomes.pop(ticket)

    def take_all(self) -> list[CommandOutcome]:
        """Every outcome not yet taken, oldest ticket first."""
        with self._cond:
            out = [self._outcomes[t] for t in sorted(self._outcomes)]
            self._outcomes.clear()
        return out

    def wake(self) -> None:
        """Wake every ``wait`` so that it sees ``stopped`` (the link is closing)."""
        with self._cond:
            self._cond.notify_all()
