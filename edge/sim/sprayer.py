"""``ScoringSprayer``: a simulated autopilot and sprayer, a real MAVLink 2 peer (issue 8).

It is a :class:`~edge.mavlink.sim_autopilot.SimAutopilot` (heartbeats, TIMESYNC answers in its
boot clock, COMMAND_ACKs, ``received()``), whose cart motion comes from a
:class:`~edge.sim.motion.CartMotion`: VFR_HUD reports the profile's ground speed and
LOCAL_POSITION_NED x the cart's position s(t) along the strip. It turns what it receives into
sprays (``edge.sim.plan``):

- NUTSEDGE_SPRAY_TARGET (NEW / UPDATE / CANCEL): ``time_capture_usec`` is in its own time base
  (µs since its boot), so the capture instant is boot + t; the target lies at field
  (s(t_capture) + x, y). With ``compensate_latency`` (default) the sprayer knows its valves and
  commands them ``valve_latency_s`` early, as firmware that owns its valves would.
- COMMAND_LONG MAV_CMD_DO_REPEAT_RELAY / DO_SET_RELAY: relay instance -> nozzle, executed at
  receipt (plus the valve latency, which the companion cannot see).

``sprays(until_s=...)`` gives where it sprayed up to a time (default now; ``math.inf``: the cart
drives on until every target it holds is sprayed), ``targets()`` the received targets in the
field frame. Scoring is ``edge.sim.score.score_run``.
"""

from __future__ import annotations

import math
import time
from typing import Any

from edge.field import Field
from edge.mavlink.relay import MAV_CMD_DO_REPEAT_RELAY, MAV_CMD_DO_SET_RELAY
from edge.mavlink.sim_autopilot import (
    SimAutopilot,
)
from edge.sim.motion import CartMotion, SpeedProfile
from edge.sim.nozzles import NozzleBar
from edge.sim.plan import (
    RelayEvent,
    Spray,
    TargetVersion,
    relay_commands,
    sprays_from_commands,
    target_commands,
)
from edge.sim.score import ScoreRegion, SprayScore, score_sprays

SPRAY_TARGET = "NUTSEDGE_SPRAY_TARGET"


class ScoringSprayer(SimAutopilot):
    """See the module docstring. Other keyword arguments go to ``SimAutopilot``."""

    def __init__(
        self,
        *,
        motion: CartMotion | None = None,
        bar: NozzleBar | None = None,
        compensate_latency: bool = True,
        **autopilot: Any,
    ) -> None:
        self.motion = motion if motion is not None else CartMotion(profile=SpeedProfile.constant(0.5))
        autopilot.setdefault("ground_speed_mps", self.motion.profile.speeds_mps[0])
        super().__init__(**autopilot)
        self.bar = bar if bar is not None else NozzleBar.evenly(count=8, width_m=0.6)
        self.compensate_latency = compensate_latency
        self._targets: list[TargetVersion] = []
        self._relay_events: list[RelayEvent] = []

    def start(self) -> ScoringSprayer:
        super().start()
        return self

    def __enter__(self) -> ScoringSprayer:
        return self.start()

    # ----------------------------------------------------------------- clocks

    def mono_ns_of_boot_usec(self, t_boot_usec: int) -> int:
        """This autopilot's time base (µs since boot, as in TIMESYNC and time_capture_usec) -> monotonic ns."""
        return int(t_boot_usec) * 1000 + self._boot_ns - 1

    def now_s(self) -> float:
        """Seconds since the cart started moving (``-inf`` before)."""
        return self.motion.t_s(time.monotonic_ns())

    # ----------------------------------------------------------------- what it did

    def targets(self) -> list[TargetVersion]:
        """Every target message received, in the field frame, in arrival order."""
        with self._lock:
            return list(self._targets)

    def relay_events(self) -> list[RelayEvent]:
        with self._lock:
            return list(self._relay_events)

    def sprays(self, *, until_s: float | None = None) -> list[Spray]:
        """Where the nozzles sprayed up to ``until_s`` (s since the motion start; None: now)."""
        end = self.now_s() if until_s is None else until_s
        return sprays_from_commands(
            self._commands()[0],
            bar=self.bar,
            position_at_s=self.motion.position_at_s,
            t_end_s=end,
        )

    def late_targets(self) -> list[int]:
        """Ids of targets that arrived after the bar had passed them (never sprayed)."""
        return self._commands()[1]

    def _commands(self) -> tuple[list[Any], list[int]]:
        lead = self.bar.valve_latency_s if self.compensate_latency else 0.0
        cmds, late = target_commands(
            self.targets(), bar=self.bar, time_at_position_s=self.motion.time_at_position_s, lead_s=lead
        )
        return cmds + relay_commands(self.relay_events(), bar=self.bar), late

    # ----------------------------------------------------------------- thread

    def _motion_sample(self) -> tuple[float, float]:
        """The shared motion's speed and position s(t) (LOCAL_POSITION_NED x = s(t))."""
        t_ns = time.monotonic_ns()
        self.ground_speed_mps = self.motion.speed_mps(t_ns)
        return self.ground_speed_mps, self.motion.position_m(t_ns)

    def _handle(self, msg: Any) -> None:
        t_received_ns = time.monotonic_ns()
        mtype = msg.get_type()
        if mtype == "COMMAND_LONG" and msg.command in (MAV_CMD_DO_SET_RELAY, MAV_CMD_DO_REPEAT_RELAY):
            # Recorded before the autopilot's handler answers with COMMAND_ACK: a sender that
            # has the ACK must find the command executed (it raced under load before).
            value = float(msg.param2) if msg.command == MAV_CMD_DO_SET_RELAY else float(msg.param3)
            event = RelayEvent(
                relay_instance=int(round(msg.param1)),
                command=int(msg.command),
                t_received_s=self.motion.t_s(t_received_ns),
                value=value,
            )
            if math.isfinite(event.t_received_s):
                with self._lock:
                    self._relay_events.append(event)
        super()._handle(msg)
        if mtype == SPRAY_TARGET:
            t_capture_ns = self.mono_ns_of_boot_usec(int(msg.time_capture_usec))
            version = TargetVersion(
                target_id=int(msg.target_id),
                flags=int(msg.flags),
                t_received_s=self.motion.t_s(t_received_ns),
                t_capture_s=self.motion.t_s(t_capture_ns),
                x_field_m=self.motion.position_m(t_capture_ns) + float(msg.x_m),
                y_field_m=float(msg.y_m),
                radius_m=float(msg.radius_m),
                confidence=float(msg.confidence),
                x_cart_m=float(msg.x_m),
                y_cart_m=float(msg.y_m),
            )
            if math.isfinite(version.t_received_s):
                with self._lock:
                    self._targets.append(version)


def score_sprayer(
    sprayer: ScoringSprayer,
    *,
    field_map: Field,
    region: ScoreRegion,
    until_s: float = math.inf,
) -> tuple[SprayScore, list[Spray]]:
    """Score what ``sprayer`` sprayed up to ``until_s`` (default: every target it holds, as if the
    cart drove on after the run) against ``field_map``; returns the score and the sprays."""
    sprays = sprayer.sprays(until_s=until_s)
    score = score_sprays(
        field_map=field_map,
        sprays=sprays,
        targets=sprayer.targets(),
        region=region,
        bar_width_m=sprayer.bar.width_m,
        late_target_ids=sprayer.late_targets(),
    )
    return score, sprays
