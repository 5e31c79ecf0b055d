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

from calib.model import CameraModel
from edge.field import Field
from edge.sim.motion import CartMotion
from edge.sim.plan import Spray
from edge.sim.score import ScoreRegion, SprayScore, seen_region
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


def drive_strip(
    daemon: Daemon,
    motion: CartMotion,
    *,
    camera: CameraModel,
    field_map: Field,
    start_x_m: float,
    end_x_m: float,
    margin_m: float = 0.05,
) -> DriveResult:
    """Run ``daemon`` (built with ``cart_motion=motion``) until the cart's field x reaches
    ``end_x_m``, then score every target its sprayer holds (as if the cart drove on)."""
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
    sprayer = daemon.sim
    if not isinstance(sprayer, ScoringSprayer):
        raise TypeError("drive_strip needs a daemon on the scoring sprayer (link.url = sim, a cart_motion)")
    region = seen_region(
        cart_x_first_m=start_x_m,
        cart_x_last_m=end_x_m,
        footprint_cart_m=camera.footprint_cart_m(),
        bar_y_range_m=sprayer.bar.y_range_m,
        field_length_m=field_map.length_m,
        margin_m=margin_m,
    )
    score, sprays = score_sprayer(sprayer, field_map=field_map, region=region, until_s=math.inf)
    return DriveResult(
        summary=summary, sprayer=sprayer, region=region, score=score, sprays=sprays, drive_s=drive_s
    )
