"""Standard-messages mode for an ArduPilot-driven sprayer: one relay per nozzle, COMMAND_LONG.

A target at ``x_cart_m`` ahead of the nozzle bar (cart frame, FRD, metres) with radius r, seen
``age_s`` ago, reaches the nozzles after the cart travels ``offset = x - r - x_nozzle - v·age``
more metres, so (DESIGN.md, issue 7)

    delay = offset / v          on-time = plant length / v = 2 r / v

both clamped (``RelayLimits``). A target that has partly passed the nozzles gets what is left
of its on-time; one that has fully passed, or that needs the cart to be moving when it stands
still, is refused with the reason.

``RelaySprayer`` schedules the commands: in ``"repeat"`` mode one MAV_CMD_DO_REPEAT_RELAY
(count 1, cycle time = on-time) per nozzle at the delay, so the autopilot itself closes the
valve even if the link dies mid-spray; in ``"set"`` mode MAV_CMD_DO_SET_RELAY on, then off.
Pulses of one nozzle that overlap are merged (a second DO_REPEAT_RELAY over a running one
would toggle the valve the wrong way). Every COMMAND_ACK is checked: a refused or missing ACK
is logged and returned by ``take_outcomes()``. When the link turns unhealthy (autopilot
heartbeat lost) every pulse not yet started is dropped and, in ``"set"`` mode, open valves are
closed: spraying stops.
"""

from __future__ import annotations

import heapq
import logging
import math
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

from edge.mavlink.errors import LinkError
from edge.mavlink.link import MavLink
from edge.mavlink.link_types import CommandOutcome, SprayTarget

log = logging.getLogger(__name__)

MAV_CMD_DO_SET_RELAY = 181
MAV_CMD_DO_REPEAT_RELAY = 182


@dataclass(frozen=True)
class Nozzle:
    """One nozzle on the bar: its relay instance and the lateral band it covers (cart frame y, m)."""

    relay_instance: int
    y_cart_m: float
    half_width_m: float


@dataclass(frozen=True)
class RelayLimits:
    """Clamps for the relay timing (seconds, m/s)."""

    min_speed_mps: float = 0.05
    min_on_s: float = 0.05
    max_on_s: float = 2.0
    max_delay_s: float = 10.0


@dataclass(frozen=True)
class RelayTiming:
    """When to open (``delay_s`` from now) and for how long; ``reason`` is set when refused."""

    delay_s: float = 0.0
    on_time_s: float = 0.0
    reason: str = ""

    @property
    def ok(self) -> bool:
        return not self.reason


def relay_timing(
    *, offset_m: float, plant_length_m: float, ground_speed_mps: float, limits: RelayLimits = RelayLimits()
) -> RelayTiming:
    """delay = offset / speed, on-time = plant length / speed, clamped (module docstring).

    ``offset_m``: distance the cart still travels until the nozzle line meets the plant's leading
    edge (negative when the edge has passed); ``plant_length_m``: along-track length sprayed.
    """
    if not (math.isfinite(offset_m) and math.isfinite(plant_length_m) and math.isfinite(ground_speed_mps)):
        return RelayTiming(reason="offset, plant length or speed is not finite")
    if plant_length_m <= 0:
        return RelayTiming(reason=f"plant length must be > 0, got {plant_length_m}")
    if ground_speed_mps < limits.min_speed_mps:
        return RelayTiming(
            reason=f"ground speed {ground_speed_mps:.3f} m/s below {limits.min_speed_mps} m/s: cannot time the spray"
        )
    delay_s = offset_m / ground_speed_mps
    on_time_s = plant_length_m / ground_speed_mps
    if delay_s < 0:  # the leading edge has passed: spray what is left of the plant, now
        on_time_s += delay_s
        delay_s = 0.0
        if on_time_s <= 0:
            return RelayTiming(reason="target already passed the nozzles")
    if delay_s > limits.max_delay_s:
        return RelayTiming(reason=f"delay {delay_s:.2f} s exceeds {limits.max_delay_s} s")
    on_time_s = min(max(on_time_s, limits.min_on_s), limits.max_on_s)
    return RelayTiming(delay_s=delay_s, on_time_s=on_time_s)


def nozzles_for(*, y_cart_m: float, radius_m: float, nozzles: Sequence[Nozzle]) -> tuple[Nozzle, ...]:
    """The nozzles whose band overlaps the plant's lateral extent [y - r, y + r] (may be empty)."""
    return tuple(
        n for n in nozzles if abs(n.y_cart_m - y_cart_m) < n.half_width_m + radius_m and n.half_width_m > 0
    )


@dataclass(frozen=True)
class RelayPlan:
    """What ``RelaySprayer.submit`` did with a target."""

    scheduled: bool
    reason: str = ""
    timing: RelayTiming | None = None
    relay_instances: tuple[int, ...] = ()


@dataclass
class _Pulse:
    relay: int
    start_ns: int
    end_ns: int
    fired: bool = False


class RelaySprayer:
    """Turns targets into per-nozzle relay commands; see the module docstring.

    Threading: ``start()`` runs one scheduler thread that fires due commands, drains COMMAND_ACK
    outcomes and stops spraying when the link turns unhealthy; ``submit`` may be called from
    any thread.
    """

    _GAP_NS = 20_000_000  # pulses closer than this on one nozzle are merged

    def __init__(
        self,
        *,
        link: MavLink,
        nozzles: Sequence[Nozzle],
        nozzle_x_cart_m: float = 0.0,
        mode: Literal["repeat", "set"] = "repeat",
        limits: RelayLimits = RelayLimits(),
    ) -> None:
        if not nozzles:
            raise ValueError("nozzles: need at least one nozzle")
        if mode not in ("repeat", "set"):
            raise ValueError(f"mode: must be 'repeat' or 'set', got {mode!r}")
        self._link = link
        self._nozzles = tuple(nozzles)
        self._nozzle_x_m = nozzle_x_cart_m
        self._mode = mode
        self._limits = limits
        self._cond = threading.Condition()
        self._heap: list[tuple[int, int, str, _Pulse]] = []  # (due_ns, seq, "on"|"off", pulse)
        self._pulses: dict[int, list[_Pulse]] = {}
        self._seq = 0
        self._outcomes: list[CommandOutcome] = []
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.dropped_unhealthy = 0

    def start(self) -> RelaySprayer:
        self._thread = threading.Thread(target=self._run, name="relay-sprayer", daemon=True)
        self._thread.start()
        return self

    def close(self) -> None:
        self._stop.set()
        with self._cond:
            self._cond.notify_all()
        if self._thread is not None:
            self._thread.join(timeout=2.0)

    def __enter__(self) -> RelaySprayer:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def submit(self, target: SprayTarget) -> RelayPlan:
        """Schedule the relay pulses for one target, or refuse it with the reason."""
        health = self._link.health()
        if not health.healthy:
            return RelayPlan(scheduled=False, reason="; ".join(health.reasons))
        motion = self._link.motion()
        if motion is None:
            return RelayPlan(scheduled=False, reason="no recent ground speed from the autopilot")
        now = time.monotonic_ns()
        age_s = max(now - target.captured_local_ns, 0) / 1e9
        offset_m = target.x_cart_m - target.radius_m - self._nozzle_x_m - motion.ground_speed_mps * age_s
        timing = relay_timing(
            offset_m=offset_m,
            plant_length_m=2 * target.radius_m,
            ground_speed_mps=motion.ground_speed_mps,
            limits=self._limits,
        )
        if not timing.ok:
            return RelayPlan(scheduled=False, reason=timing.reason, timing=timing)
        chosen = nozzles_for(y_cart_m=target.y_cart_m, radius_m=target.radius_m, nozzles=self._nozzles)
        if not chosen:
            return RelayPlan(
                scheduled=False, reason=f"y {target.y_cart_m:.3f} m is outside the nozzle bar", timing=timing
            )
        start_ns = now + int(timing.delay_s * 1e9)
        end_ns = start_ns + int(timing.on_time_s * 1e9)
        with self._cond:
            for nozzle in chosen:
                self._add_pulse(nozzle.relay_instance, start_ns, end_ns)
            self._cond.notify_all()
        return RelayPlan(
            scheduled=True, timing=timing, relay_instances=tuple(n.relay_instance for n in chosen)
        )

    def take_outcomes(self) -> list[CommandOutcome]:
        """COMMAND_ACK outcomes (good and bad) since the last call; failures were also logged."""
        with self._cond:
            out, self._outcomes = self._outcomes, []
        return out

    # ----------------------------------------------------------------- scheduling (under _cond)

    def _push(self, due_ns: int, kind: str, pulse: _Pulse) -> None:
        self._seq += 1
        heapq.heappush(self._heap, (due_ns, self._seq, kind, pulse))

    def _add_pulse(self, relay: int, start_ns: int, end_ns: int) -> None:
        pulses = self._pulses.setdefault(relay, [])
        for p in pulses:
            if start_ns <= p.end_ns + self._GAP_NS and end_ns >= p.start_ns - self._GAP_NS:
                if not p.fired:  # not started: widen it (its heap entry is re-pushed if it moved earlier)
                    if start_ns < p.start_ns:
                        p.start_ns = start_ns
                        self._push(start_ns, "on", p)
                    p.end_ns = max(p.end_ns, end_ns)
                    return
                if self._mode == "set":  # open valve: just close it later
                    if end_ns > p.end_ns:
                        p.end_ns = end_ns
                        self._push(end_ns, "off", p)
                    return
                # a running DO_REPEAT_RELAY pulse cannot be extended: queue the rest after it
                start_ns = p.end_ns + self._GAP_NS
                if end_ns <= start_ns:
                    return
        pulse = _Pulse(relay, start_ns, end_ns)
        pulses.append(pulse)
        self._push(start_ns, "on", pulse)

    # ----------------------------------------------------------------- thread

    def _run(self) -> None:
        while not self._stop.is_set():
            due: list[tuple[str, _Pulse]] = []
            with self._cond:
                now = time.monotonic_ns()
                while self._heap and self._heap[0][0] <= now:
                    due_ns, _, kind, pulse = heapq.heappop(self._heap)
                    if kind == "on" and (pulse.fired or due_ns != pulse.start_ns):
                        continue  # stale entry of a pulse that was moved or already fired
                    if kind == "off" and due_ns != pulse.end_ns:
                        continue  # stale entry of an extended pulse
                    due.append((kind, pulse))
                wait_s = 0.05 if not self._heap else min(max((self._heap[0][0] - now) / 1e9, 0.0), 0.05)
            if due or self._pending_pulses():
                health = self._link.health()
                if not health.healthy:
                    self._stop_spraying("; ".join(health.reasons))
                    due = [(k, p) for k, p in due if k == "off"]
            for kind, pulse in due:
                try:
                    self._fire(kind, pulse)
                except LinkError as err:  # closed under us: nothing more can be sent
                    log.warning("relay sprayer: %s", err)
            self._drain_outcomes()
            with self._cond:
                self._cond.wait(wait_s)

    def _pending_pulses(self) -> bool:
        with self._cond:
            return any(not p.fired for ps in self._pulses.values() for p in ps)

    def _fire(self, kind: str, pulse: _Pulse) -> None:
        now = time.monotonic_ns()
        if kind == "on":
            with self._cond:
                pulse.fired = True
                on_s = max(pulse.end_ns - now, 0) / 1e9
                if self._mode == "set":
                    self._push(pulse.end_ns, "off", pulse)
            if self._mode == "repeat":
                on_s = min(max(on_s, self._limits.min_on_s), self._limits.max_on_s)
                params: tuple[float, ...] = (float(pulse.relay), 1.0, on_s)
                self._link.send_command_long(command=MAV_CMD_DO_REPEAT_RELAY, params=params)
            else:
                self._link.send_command_long(command=MAV_CMD_DO_SET_RELAY, params=(float(pulse.relay), 1.0))
        else:
            self._link.send_command_long(command=MAV_CMD_DO_SET_RELAY, params=(float(pulse.relay), 0.0))
        with self._cond:  # forget pulses that are over
            for relay, ps in self._pulses.items():
                self._pulses[relay] = [p for p in ps if not (p.fired and p.end_ns < now)]

    def _stop_spraying(self, reason: str) -> None:
        with self._cond:
            dropped = 0
            open_valves: list[_Pulse] = []
            for relay, ps in self._pulses.items():
                dropped += sum(1 for p in ps if not p.fired)
                open_valves += [p for p in ps if p.fired and self._mode == "set"]
                self._pulses[relay] = []
            self._heap.clear()
            self.dropped_unhealthy += dropped
        if dropped:
            log.warning("relay sprayer: link unhealthy (%s): %d pulses dropped", reason, dropped)
        for p in open_valves:
            try:
                self._link.send_command_long(command=MAV_CMD_DO_SET_RELAY, params=(float(p.relay), 0.0))
            except Exception as err:  # the link may be closed; the autopilot's failsafe is the backstop
                log.warning("relay sprayer: could not close relay %d: %s", p.relay, err)

    def _drain_outcomes(self) -> None:
        outcomes = self._link.take_command_outcomes()
        for o in outcomes:
            if not o.ok:
                log.warning("relay command %d %s failed: %s", o.command, o.params[:3], o.result_name)
        if outcomes:
            with self._cond:
                self._outcomes.extend(outcomes)


__all__ = [
    "MAV_CMD_DO_REPEAT_RELAY",
    "MAV_CMD_DO_SET_RELAY",
    "Nozzle",
    "RelayLimits",
    "RelayPlan",
    "RelaySprayer",
    "RelayTiming",
    "nozzles_for",
    "relay_timing",
]
