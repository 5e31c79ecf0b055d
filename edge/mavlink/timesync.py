"""MAVLink TIMESYNC: the offset from our clock (``time.monotonic_ns``) to the autopilot's.

A request carries ``ts1`` = our time and ``tc1 = 0``; the autopilot mirrors ``ts1`` and puts its
own time (ns since its boot) in ``tc1``. With the reply back at our time ``now``:

    rtt    = now - ts1
    offset = tc1 - (ts1 + now) / 2          so  t_autopilot = t_local + offset

and the true offset lies within ``offset ± rtt / 2``. The estimate is the offset of the sample
with the smallest round trip among the last few (the least uncertain one). A sample whose
interval does not overlap the estimate's means the autopilot's time base changed (it
rebooted): the old samples are dropped.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class TimesyncSample:
    """One TIMESYNC round trip: offset (autopilot minus local) and round trip, in ns."""

    offset_ns: int
    rtt_ns: int
    received_local_ns: int


@dataclass(frozen=True)
class TimeFix:
    """The current offset estimate, its uncertainty (half the best round trip) and its age."""

    offset_ns: int
    uncertainty_ns: int
    samples: int
    last_sample_local_ns: int

    def to_autopilot_usec(self, local_ns: int) -> int:
        """A local ``time.monotonic_ns`` reading in the autopilot's time base, in µs."""
        return (local_ns + self.offset_ns) // 1000


def timesync_sample(*, ts1_local_ns: int, tc1_remote_ns: int, now_local_ns: int) -> TimesyncSample:
    """The sample a TIMESYNC reply gives (see the module docstring)."""
    rtt_ns = now_local_ns - ts1_local_ns
    offset_ns = tc1_remote_ns - (ts1_local_ns + now_local_ns) // 2
    return TimesyncSample(offset_ns=offset_ns, rtt_ns=rtt_ns, received_local_ns=now_local_ns)


class TimesyncEstimator:
    """Keeps the last ``window`` accepted samples; ``fix`` gives the estimate while it is fresh.

    Not thread-safe: the link's reader thread owns it and publishes ``fix()`` snapshots.
    """

    def __init__(
        self, *, window: int = 8, max_rtt_ns: int = 200_000_000, max_age_ns: int = 10_000_000_000
    ) -> None:
        if window < 1 or max_rtt_ns <= 0 or max_age_ns <= 0:
            raise ValueError("window, max_rtt_ns and max_age_ns must be positive")
        self._window = window
        self._max_rtt_ns = max_rtt_ns
        self._max_age_ns = max_age_ns
        self._samples: list[TimesyncSample] = []
        self.rejected_rtt = 0
        self.resets = 0

    def add(self, sample: TimesyncSample) -> bool:
        """Take a sample; False (and not used) when its round trip is negative or too long."""
        if sample.rtt_ns < 0 or sample.rtt_ns > self._max_rtt_ns:
            self.rejected_rtt += 1
            return False
        best = self._best()
        if best is not None:
            gap_ns = abs(sample.offset_ns - best.offset_ns)
            if gap_ns > (sample.rtt_ns + best.rtt_ns) // 2 + 1_000_000:  # 1 ms for clock granularity
                self._samples.clear()
                self.resets += 1
        self._samples.append(sample)
        del self._samples[: -self._window]
        return True

    def clear(self) -> None:
        """Forget every sample (the peer was lost and may come back with another time base)."""
        self._samples.clear()

    def _best(self) -> TimesyncSample | None:
        return min(self._samples, key=lambda s: s.rtt_ns) if self._samples else None

    def fix(self, now_local_ns: int) -> TimeFix | None:
        """The estimate, or None with no sample younger than ``max_age_ns``."""
        best = self._best()
        if best is None:
            return None
        last_ns = max(s.received_local_ns for s in self._samples)
        if now_local_ns - last_ns > self._max_age_ns:
            return None
        return TimeFix(
            offset_ns=best.offset_ns,
            uncertainty_ns=best.rtt_ns // 2,
            samples=len(self._samples),
            last_sample_local_ns=last_ns,
        )


__all__ = ["TimeFix", "TimesyncEstimator", "TimesyncSample", "timesync_sample"]
