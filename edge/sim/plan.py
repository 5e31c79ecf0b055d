"""From what the sprayer received to where it sprayed: pure functions, no clock, no I/O.

Times are seconds since the cart's motion started (``edge.sim.motion.CartMotion``); positions
are field metres (edge.field). Two inputs:

- **Targets** (NUTSEDGE_SPRAY_TARGET): a target captured at t_c with cart-frame (x, y) lies at
  field (s(t_c) + x, y). Its nozzles (those whose band overlaps [y - r, y + r]) are commanded
  open from when the bar (at cart x = x_bar) reaches field x - r until it passes x + r, i.e.
  t_on = T(x - r - x_bar), t_off = T(x + r - x_bar) with T the inverse of s, both ``lead_s``
  earlier when the sprayer compensates its known valve latency. A target version (NEW, each
  UPDATE, a CANCEL) rules from its receipt until the next one of the same id arrives, so an
  update moves only what is not yet sprayed and a cancel closes the valve. Nothing is commanded
  before the target arrived: one that arrives after the bar passed it is *late*.
- **Relay commands** (COMMAND_LONG, standard-messages mode): MAV_CMD_DO_REPEAT_RELAY opens the
  relay's nozzle at receipt for the cycle time (count 1, as ``RelaySprayer`` sends it);
  MAV_CMD_DO_SET_RELAY on / off opens / closes it at receipt.

Every commanded interval becomes a physical one ``valve_latency_s`` later; overlapping
intervals of one nozzle merge (one valve, open once); each merged interval is one
:class:`Spray`, a rectangle (the nozzle's band) x [bar x at opening - depth/2, bar x at closing
+ depth/2].
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from edge.mavlink.relay import MAV_CMD_DO_REPEAT_RELAY, MAV_CMD_DO_SET_RELAY
from edge.sim.nozzles import NozzleBar

TARGET_FLAG_CANCEL = 4


@dataclass(frozen=True)
class TargetVersion:
    """One received NUTSEDGE_SPRAY_TARGET, put in the field frame."""

    target_id: int
    flags: int
    t_received_s: float
    t_capture_s: float
    x_field_m: float
    y_field_m: float
    radius_m: float
    confidence: float
    x_cart_m: float = 0.0
    y_cart_m: float = 0.0

    @property
    def cancel(self) -> bool:
        return bool(self.flags & TARGET_FLAG_CANCEL)


@dataclass(frozen=True)
class RelayEvent:
    """One received relay COMMAND_LONG: ``command`` 181 (SET: ``value`` 1 on / 0 off) or 182
    (REPEAT: ``value`` = cycle time, s)."""

    relay_instance: int
    command: int
    t_received_s: float
    value: float


@dataclass(frozen=True)
class Command:
    """A nozzle commanded open over [t_on_s, t_off_s] for ``target_id`` (None: a relay command)."""

    nozzle: int
    t_on_s: float
    t_off_s: float
    target_id: int | None


@dataclass(frozen=True)
class Spray:
    """Where one nozzle sprayed: the rectangle [x0, x1] x [y0, y1] in field metres."""

    nozzle: int
    relay_instance: int
    x0_m: float
    x1_m: float
    y0_m: float
    y1_m: float
    t_open_s: float
    t_close_s: float
    target_ids: tuple[int, ...]

    @property
    def area_m2(self) -> float:
        return max(self.x1_m - self.x0_m, 0.0) * max(self.y1_m - self.y0_m, 0.0)

    def contains(self, x_m: float, y_m: float) -> bool:
        return self.x0_m <= x_m <= self.x1_m and self.y0_m <= y_m <= self.y1_m

    def to_dict(self) -> dict[str, object]:
        return {
            "nozzle": self.nozzle,
            "relay": self.relay_instance,
            "x0_m": round(self.x0_m, 5),
            "x1_m": round(self.x1_m, 5),
            "y0_m": round(self.y0_m, 5),
            "y1_m": round(self.y1_m, 5),
            "t_open_s": round(self.t_open_s, 5),
            "t_close_s": round(self.t_close_s, 5),
            "target_ids": list(self.target_ids),
        }


def target_commands(
    versions: Sequence[TargetVersion],
    *,
    bar: NozzleBar,
    time_at_position_s: Callable[[float], float],
    lead_s: float,
) -> tuple[list[Command], list[int]]:
    """Commanded intervals of every target (module docstring); returns (commands, late target ids).

    ``time_at_position_s(x)``: when the cart's reference point reaches field x (inverse of s).
    """
    by_id: dict[int, list[TargetVersion]] = {}
    for v in versions:
        by_id.setdefault(v.target_id, []).append(v)
    commands: list[Command] = []
    late: list[int] = []
    for tid, vs in by_id.items():
        vs = sorted(vs, key=lambda v: v.t_received_s)
        produced = False
        for k, v in enumerate(vs):
            if v.cancel:
                continue
            valid_to = vs[k + 1].t_received_s if k + 1 < len(vs) else math.inf
            t_on = time_at_position_s(v.x_field_m - v.radius_m - bar.x_cart_m) - lead_s
            t_off = time_at_position_s(v.x_field_m + v.radius_m - bar.x_cart_m) - lead_s
            t_on, t_off = max(t_on, v.t_received_s), min(t_off, valid_to)
            if not t_off > t_on:
                continue
            for n in bar.covering(y_m=v.y_field_m, radius_m=v.radius_m):
                commands.append(Command(nozzle=n, t_on_s=t_on, t_off_s=t_off, target_id=tid))
                produced = True
        if not produced and not any(v.cancel for v in vs):
            late.append(tid)
    return commands, late


def relay_commands(events: Sequence[RelayEvent], *, bar: NozzleBar) -> list[Command]:
    """Commanded intervals of relay COMMAND_LONGs (module docstring); unknown relays are ignored."""
    commands: list[Command] = []
    open_since: dict[int, float] = {}
    for e in sorted(events, key=lambda e: e.t_received_s):
        n = bar.index_of_relay(e.relay_instance)
        if n is None:
            continue
        if e.command == MAV_CMD_DO_REPEAT_RELAY:
            if e.value > 0:
                commands.append(
                    Command(nozzle=n, t_on_s=e.t_received_s, t_off_s=e.t_received_s + e.value, target_id=None)
                )
        elif e.command == MAV_CMD_DO_SET_RELAY:
            if e.value >= 0.5:
                open_since.setdefault(n, e.t_received_s)
            elif n in open_since:
                commands.append(
                    Command(nozzle=n, t_on_s=open_since.pop(n), t_off_s=e.t_received_s, target_id=None)
                )
    for n, t_on in open_since.items():  # still open: until the end of the run
        commands.append(Command(nozzle=n, t_on_s=t_on, t_off_s=math.inf, target_id=None))
    return commands


def sprays_from_commands(
    commands: Sequence[Command],
    *,
    bar: NozzleBar,
    position_at_s: Callable[[float], float],
    t_end_s: float = math.inf,
) -> list[Spray]:
    """Shift by the valve latency, merge per nozzle, clip at ``t_end_s`` and place on the field.

    An interval that has not opened by ``t_end_s`` did not spray; one still open is closed
    there; one that never closes (the cart stopped on it, a relay left on) needs a finite
    ``t_end_s`` and is dropped without one.
    """
    lat = bar.valve_latency_s
    per_nozzle: dict[int, list[tuple[float, float, set[int]]]] = {}
    for c in sorted(commands, key=lambda c: (c.nozzle, c.t_on_s)):
        t0, t1 = c.t_on_s + lat, min(c.t_off_s + lat, t_end_s)
        if not (math.isfinite(t0) and math.isfinite(t1)) or t0 >= t_end_s or t1 <= t0:
            continue
        ids = {c.target_id} if c.target_id is not None else set()
        runs = per_nozzle.setdefault(c.nozzle, [])
        if runs and t0 <= runs[-1][1]:
            a, b, got = runs[-1]
            runs[-1] = (a, max(b, t1), got | ids)
        else:
            runs.append((t0, t1, ids))
    half_depth = bar.footprint_depth_m / 2
    sprays = []
    for n, runs in sorted(per_nozzle.items()):
        nz = bar.nozzles[n]
        for t0, t1, ids in runs:
            sprays.append(
                Spray(
                    nozzle=n,
                    relay_instance=nz.relay_instance,
                    x0_m=position_at_s(t0) + bar.x_cart_m - half_depth,
                    x1_m=position_at_s(t1) + bar.x_cart_m + half_depth,
                    y0_m=nz.y_cart_m - nz.half_width_m,
                    y1_m=nz.y_cart_m + nz.half_width_m,
                    t_open_s=t0,
                    t_close_s=t1,
                    target_ids=tuple(sorted(ids)),
                )
            )
    return sprays
