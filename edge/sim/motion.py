"""The simulated cart's motion along the strip: a speed profile and the position s(t) it gives.

A :class:`SpeedProfile` is a list of (t, speed) knots (seconds since the motion started, m/s);
the speed is linear between knots and constant before the first and after the last, so the
distance driven is piecewise quadratic and its inverse (when does the cart reach x?) has a
closed form. :class:`CartMotion` anchors a profile at a monotonic instant and a start position:
the simulated camera renders frame k at ``position_m(t_k)`` and the scoring sprayer reports and
sprays with the same function, so both agree by construction (one clock, one cart).

Field frame (edge.field): x along the strip, the cart's reference point (the nozzle bar centre)
at field x = s(t), y = 0, heading +x.
"""

from __future__ import annotations

import bisect
import math
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass


class ProfileError(ValueError):
    """A speed profile is malformed; the message says which knot and what is expected."""


@dataclass(frozen=True)
class SpeedProfile:
    """Speed knots ``((t_s, speed_mps), ...)``, t strictly increasing from 0, speeds >= 0.

    Build with :meth:`constant`, :meth:`from_knots` or :meth:`parse` (which validate).
    """

    times_s: tuple[float, ...]
    speeds_mps: tuple[float, ...]
    distances_m: tuple[float, ...]
    """Distance driven at each knot time (the integral of the speed), distances_m[0] = 0."""

    @classmethod
    def constant(cls, speed_mps: float) -> SpeedProfile:
        return cls.from_knots([(0.0, speed_mps)])

    @classmethod
    def from_knots(cls, knots: Sequence[tuple[float, float]]) -> SpeedProfile:
        """Validate knots; a first knot after t = 0 gets a knot (0, its speed) before it."""
        if not knots:
            raise ProfileError("speed profile: needs at least one (t_s, speed_mps) knot")
        ts = [float(t) for t, _ in knots]
        vs = [float(v) for _, v in knots]
        for i, (t, v) in enumerate(zip(ts, vs, strict=True)):
            if not (math.isfinite(t) and math.isfinite(v)):
                raise ProfileError(f"speed profile: knot {i} ({t}, {v}) is not finite")
            if v < 0:
                raise ProfileError(
                    f"speed profile: knot {i}: speed must be >= 0 m/s (the cart drives +x), got {v}"
                )
            if t < 0:
                raise ProfileError(f"speed profile: knot {i}: time must be >= 0 s, got {t}")
            if i and t <= ts[i - 1]:
                raise ProfileError(f"speed profile: knot {i}: times must increase, got {ts[i - 1]} then {t}")
        if ts[0] > 0:
            ts.insert(0, 0.0)
            vs.insert(0, vs[0])
        d = [0.0]
        for i in range(1, len(ts)):
            d.append(d[-1] + 0.5 * (vs[i - 1] + vs[i]) * (ts[i] - ts[i - 1]))
        return cls(times_s=tuple(ts), speeds_mps=tuple(vs), distances_m=tuple(d))

    @classmethod
    def parse(cls, text: str) -> SpeedProfile:
        """``"1.0"`` (constant) or ``"0:0.5,4:1.0,8:2.0"`` (t_s:speed_mps knots)."""
        text = text.strip()
        try:
            if ":" not in text:
                return cls.constant(float(text))
            knots = []
            for part in text.split(","):
                t, v = part.split(":")
                knots.append((float(t), float(v)))
        except ValueError as exc:
            raise ProfileError(
                f"speed profile {text!r}: expected a speed (1.0) or t_s:speed knots (0:0.5,4:1.0)"
            ) from exc
        return cls.from_knots(knots)

    def to_knots(self) -> list[tuple[float, float]]:
        return list(zip(self.times_s, self.speeds_mps, strict=True))

    @property
    def max_speed_mps(self) -> float:
        return max(self.speeds_mps)

    def _segment(self, t_s: float) -> int:
        """Index i of the knot at or before t (0 for t < 0)."""
        return max(bisect.bisect_right(self.times_s, t_s) - 1, 0)

    def speed_mps(self, t_s: float) -> float:
        i = self._segment(t_s)
        if t_s <= 0 or i == len(self.times_s) - 1:
            return self.speeds_mps[i]
        t0, t1 = self.times_s[i], self.times_s[i + 1]
        v0, v1 = self.speeds_mps[i], self.speeds_mps[i + 1]
        return v0 + (v1 - v0) * (t_s - t0) / (t1 - t0)

    def distance_m(self, t_s: float) -> float:
        """Distance driven since t = 0 (negative before it, at the first speed)."""
        if t_s <= 0:
            return self.speeds_mps[0] * t_s
        i = self._segment(t_s)
        dt = t_s - self.times_s[i]
        v0 = self.speeds_mps[i]
        if i == len(self.times_s) - 1:
            return self.distances_m[i] + v0 * dt
        a = (self.speeds_mps[i + 1] - v0) / (self.times_s[i + 1] - self.times_s[i])
        return self.distances_m[i] + v0 * dt + 0.5 * a * dt * dt

    def time_at_distance_s(self, d_m: float) -> float:
        """The first time the cart has driven ``d_m``; ``inf`` if it never does (it stops first).

        Inverse of :meth:`distance_m`: in a segment with acceleration a,
        d = D_i + v_i dt + a dt² / 2, so dt = (-v_i + sqrt(v_i² + 2 a (d - D_i))) / a.
        """
        if not math.isfinite(d_m):
            return d_m
        if d_m <= 0:
            v0 = self.speeds_mps[0]
            if d_m == 0:
                return 0.0
            return d_m / v0 if v0 > 0 else -math.inf
        j = bisect.bisect_left(self.distances_m, d_m)
        if j >= len(self.distances_m):  # beyond the last knot
            v = self.speeds_mps[-1]
            return self.times_s[-1] + (d_m - self.distances_m[-1]) / v if v > 0 else math.inf
        i = j - 1  # D_i < d <= D_j, so segment i has positive length
        rest = d_m - self.distances_m[i]
        v0 = self.speeds_mps[i]
        a = (self.speeds_mps[j] - v0) / (self.times_s[j] - self.times_s[i])
        dt = rest / v0 if abs(a) < 1e-12 else (-v0 + math.sqrt(max(v0 * v0 + 2 * a * rest, 0.0))) / a
        return min(self.times_s[i] + max(dt, 0.0), self.times_s[j])


class CartMotion:
    """A profile anchored at a monotonic instant: ``position_m(t_mono_ns)`` in field metres.

    Before :meth:`start` the cart stands at ``start_x_m`` (speed 0), so a daemon can open its
    camera, model and link before the strip starts to move under it. Thread-safe: ``start``
    sets one integer once; every other method only reads.
    """

    def __init__(self, *, profile: SpeedProfile, start_x_m: float = 0.0) -> None:
        self.profile = profile
        self.start_x_m = start_x_m
        self._t0_ns: int | None = None
        self._lock = threading.Lock()

    def start(self, t0_mono_ns: int | None = None) -> int:
        """Start driving at ``t0_mono_ns`` (default now); later calls keep the first instant."""
        with self._lock:
            if self._t0_ns is None:
                self._t0_ns = time.monotonic_ns() if t0_mono_ns is None else int(t0_mono_ns)
            return self._t0_ns

    @property
    def t0_mono_ns(self) -> int | None:
        return self._t0_ns

    def t_s(self, t_mono_ns: int) -> float:
        """Seconds since the motion started (``-inf`` before it)."""
        t0 = self._t0_ns
        return -math.inf if t0 is None else (t_mono_ns - t0) / 1e9

    def position_m(self, t_mono_ns: int) -> float:
        """s(t): the cart's field x (its reference point, the nozzle bar centre) at ``t_mono_ns``."""
        t = self.t_s(t_mono_ns)
        return self.start_x_m if t == -math.inf else self.start_x_m + self.profile.distance_m(t)

    def speed_mps(self, t_mono_ns: int) -> float:
        t = self.t_s(t_mono_ns)
        return 0.0 if t == -math.inf else self.profile.speed_mps(t)

    def position_at_s(self, t_s: float) -> float:
        """s at ``t_s`` seconds after the start."""
        return self.start_x_m + self.profile.distance_m(t_s)

    def time_at_position_s(self, x_m: float) -> float:
        """Seconds after the start when the cart's reference point reaches field x (may be ±inf)."""
        return self.profile.time_at_distance_s(x_m - self.start_x_m)
