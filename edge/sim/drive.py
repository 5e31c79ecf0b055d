"""Drive a bounded strip in closed loop and score it: the daemon runs until the simulated cart
reaches ``end_x_m``, then its scoring sprayer's sprays are scored against the field's truth over
the part of the strip the camera saw (benchmarks/bench_closed_loop.py and the closed-loop
tests)."""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from edge.sim.plan import Spray
from edge.sim.rig import SimRig
from edge.sim.score import ScoreRegion, SprayScore
from edge.sim.sprayer import ScoringSprayer, score_sprayer

if TYPE_CHECKING:
    from edge.daemon import Daemon


@dataclass(frozen=True)
class DriveResult:
    summary: dict[str, Any]
    """The daemon's own run summary."""
    sprayer: ScoringSprayer
    region: ScoreRegion
    score: SprayScore
    sprays: list[Spray]
    drive_s: float
    """Wall time from the cart's start to the daemon's stop, s (NaN if it never started)."""


def drive_strip(daemon: Daemon, rig: SimRig, *, start_x_m: float, end_x_m: float) -> DriveResult:
    """Run ``daemon`` (built with ``rig=rig``, a rig on a shared cart) until the cart's field x
    reaches ``end_x_m``, then score every target its sprayer holds (as if the cart drove on)
    over the strip from ``start_x_m`` to ``end_x_m`` the camera saw."""
    motion = rig.motion
    if motion is None:
        raise TypeError(
            "drive_strip needs a rig on a shared cart (a sim: camera, link.url = sim, sim.laps = 1)"
        )
    done = threading.Event()

    def stop_at_end() -> None:
        while not done.wait(0.02):
            if motion.t0_mono_ns is not None and motion.position_m(time.monotonic_ns()) >= end_x_m:
                daemon.request_stop("strip length")
                return

    threading.Thread(target=stop_at_end, name="strip-end", daemon=True).start()
    try:
        summary = daemon.run()
    finally:
        done.set()
    t0 = motion.t0_mono_ns
    drive_s = (time.monotonic_ns() - t0) / 1e9 if t0 is not None else math.nan
    sprayer, field_map, camera = rig.autopilot, rig.field, daemon.parts.camera
    if not isinstance(sprayer, ScoringSprayer) or field_map is None or camera is None:
        raise TypeError("drive_strip: the daemon did not start its rig's camera and scoring sprayer")
    region = rig.scored_region(camera, cart_x_first_m=start_x_m, cart_x_last_m=end_x_m)
    score, sprays = score_sprayer(sprayer, field_map=field_map, region=region, until_s=math.inf)
    return DriveResult(
        summary=summary, sprayer=sprayer, region=region, score=score, sprays=sprays, drive_s=drive_s
    )
