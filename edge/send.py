"""One frame's targets out: the drop rules, the write-ahead journal and the link or the relay.

Write-ahead with group commit: every target the frame will try is journalled as an ``intent`` in
one durable write before any goes on the wire, then the outcomes (``sent`` with the autopilot's
capture time, or ``dropped`` with the reason) in a second one, before anything reports them. A
SIGKILL in between leaves intents without outcome, which ``edge.journal.read_journal`` lists;
nothing reported as sent is ever lost. A ``JournalError`` goes to the caller, which must stop
spraying.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field

from edge.config import TargetsConfig
from edge.journal import JournalEntry, TargetJournal
from edge.mavlink.link import TARGET_FLAG_NEW, TARGET_FLAG_UPDATE, MavLink, SendResult, SprayTarget
from edge.mavlink.relay import RelaySprayer
from edge.targets import Update, drop_reason_for


@dataclass
class SentTargets:
    """What one frame sent: target ids and where (cart frame, m, at capture), and the reasons
    (their short key: ``link``, ``stale frame`` ...) of the ones dropped."""

    ids: list[int] = field(default_factory=list)
    xy_cart_m: list[tuple[float, float]] = field(default_factory=list)
    dropped: list[str] = field(default_factory=list)


def reason_key(reason: str) -> str:
    """The counted part of a drop reason (``link: no heartbeat (3.2 s)`` -> ``link``)."""
    return reason.split(" (")[0].split(":")[0]


@dataclass
class TargetSender:
    """Sends the targets of each frame through ``link`` (or ``relay``), journalled in ``journal``."""

    journal: TargetJournal
    link: MavLink
    relay: RelaySprayer | None
    rules: TargetsConfig

    def send(
        self,
        updates: list[Update],
        *,
        frame_index: int,
        t_capture_ns: int,
        s_capture_m: float,
        model_healthy: bool,
    ) -> SentTargets:
        """Filter (``edge.targets.drop_reason_for``), journal and send the tracks ``updates`` marks
        to send; raises JournalError when the journal cannot be written."""
        out = SentTargets()
        outcomes: list[JournalEntry] = []
        to_send: list[tuple[Update, SprayTarget, JournalEntry]] = []
        for u in updates:
            if not u.send:
                continue
            t = u.track
            x, y = t.cart_xy_m(s_capture_m)  # where the plant was, in the cart frame, at capture time
            entry = JournalEntry(
                event="intent",
                target_id=t.target_id,
                x_cart_m=round(x, 4),
                y_cart_m=round(y, 4),
                radius_m=t.radius_m,
                confidence=round(t.confidence, 4),
                frame_index=frame_index,
                extra={"update": t.sent_xy_odom_m is not None},
            )
            reason = drop_reason_for(
                self.rules,
                x_cart_m=x,
                y_cart_m=y,
                confidence=t.confidence,
                age_ms=(time.monotonic_ns() - t_capture_ns) / 1e6,
                model_healthy=model_healthy,
            )
            if reason:
                outcomes.append(self._dropped(entry, reason, out))
                continue
            target = SprayTarget(
                target_id=t.target_id,
                x_cart_m=x,
                y_cart_m=y,
                radius_m=t.radius_m,
                confidence=t.confidence,
                captured_local_ns=t_capture_ns,
                flags=TARGET_FLAG_NEW
                if t.sent_xy_odom_m is None
                else TARGET_FLAG_UPDATE,  # NEW until one went out
            )
            to_send.append((u, target, entry))
        self.journal.record([e for _, _, e in to_send])
        for u, target, entry in to_send:
            if self.relay is not None:
                plan = self.relay.submit(target)
                result = SendResult(sent=plan.scheduled, reason=plan.reason)
            else:
                result = self.link.send_target(target)
            if result.sent:
                outcomes.append(
                    dataclasses.replace(entry, event="sent", capture_time_usec=result.time_capture_usec)
                )
                u.track.mark_sent()
                out.ids.append(target.target_id)
                out.xy_cart_m.append((target.x_cart_m, target.y_cart_m))
            else:
                outcomes.append(self._dropped(entry, f"link: {result.reason}", out))
        self.journal.record(outcomes)
        return out

    @staticmethod
    def _dropped(entry: JournalEntry, reason: str, out: SentTargets) -> JournalEntry:
        out.dropped.append(reason_key(reason))
        return dataclasses.replace(entry, event="dropped", reason=reason)
