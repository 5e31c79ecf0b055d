"""``nutsedge sim-sprayer``: the scoring sprayer as a process (a simulated autopilot and sprayer).

nutsedge sim-sprayer --field FIELD --url udpin:127.0.0.1:14550 --speed 1.0 [--profile 0:0.5,4:1.0]
                     [--nozzles 8] [--bar-width-m 0.6] [--latency-ms 20] [--score-out DIR]
                     [--key KEYFILE] [--duration-s S]

It heartbeats as an ArduPilot rover, drives the cart along the strip (the profile starts when the
process starts), answers TIMESYNC, records every target and relay command, and on SIGTERM /
SIGINT (or after ``--duration-s``) scores what it sprayed so far against the field, prints the
table, writes ``score.json`` and ``score.png`` to ``--score-out`` and exits 0.

As a separate process its s(t) starts at its own start, so a simulated camera in another
process agrees with it only as well as their start instants do; in ``nutsedge run`` with
``link.url = "sim"`` the daemon runs this sprayer in-process on the camera's own clock. Counted
plants: those between the camera's near edge at the start (``--camera-near-m`` ahead of the bar)
and where the bar is at the end, within the bar's reach.
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
import time
from pathlib import Path
from types import FrameType


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(prog="nutsedge sim-sprayer", description=__doc__.split("\n")[0])
    p.add_argument("--field", default="default", help="field JSON (default: the bundled demo field)")
    p.add_argument("--url", default="udpin:127.0.0.1:14550", help="pymavlink connection string to listen on")
    p.add_argument("--speed", type=float, default=1.0, help="constant ground speed, m/s")
    p.add_argument("--profile", help="speed knots t_s:speed_mps,... (overrides --speed)")
    p.add_argument("--start-x-m", type=float, default=0.0, help="where on the strip the cart starts")
    p.add_argument("--nozzles", type=int, default=8)
    p.add_argument("--bar-width-m", type=float, default=0.6)
    p.add_argument("--latency-ms", type=float, default=20.0, help="valve latency")
    p.add_argument("--no-compensate", action="store_true", help="do not open valves early by the latency")
    p.add_argument(
        "--camera-near-m", type=float, default=0.08, help="camera footprint's near edge ahead of the bar"
    )
    p.add_argument("--score-out", type=Path, help="folder for score.json and score.png")
    p.add_argument("--key", type=Path, help="32-byte signing key file (chmod 600)")
    p.add_argument("--system-id", type=int, default=1)
    p.add_argument("--duration-s", type=float, default=0.0, help="stop after this long (0: until SIGTERM)")
    a = p.parse_args(argv)

    from edge.field import DEFAULT_FIELD, FieldError, load_field
    from edge.mavlink.errors import LinkError
    from edge.mavlink.signing import load_signing_key
    from edge.sim.motion import CartMotion, ProfileError, SpeedProfile
    from edge.sim.nozzles import NozzleBar
    from edge.sim.score import ScoreRegion, write_score
    from edge.sim.sprayer import ScoringSprayer, score_sprayer

    try:
        field_map = load_field(DEFAULT_FIELD if a.field in ("", "default") else a.field)
        profile = SpeedProfile.parse(a.profile) if a.profile else SpeedProfile.constant(a.speed)
        bar = NozzleBar.evenly(count=a.nozzles, width_m=a.bar_width_m, valve_latency_s=a.latency_ms / 1000)
        key = load_signing_key(a.key) if a.key else None
    except (FieldError, ProfileError, ValueError, OSError) as exc:
        print(f"nutsedge sim-sprayer: {exc}", file=sys.stderr)
        return 2
    stop = threading.Event()

    def on_signal(signum: int, _frame: FrameType | None) -> None:
        stop.set()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    motion = CartMotion(profile=profile, start_x_m=a.start_x_m)
    sprayer = ScoringSprayer(
        url=a.url,
        system_id=a.system_id,
        motion=motion,
        bar=bar,
        compensate_latency=not a.no_compensate,
        signing_key=key,
    )
    try:
        sprayer.start()
    except (LinkError, OSError, ValueError) as exc:  # a bad URL (serial errors are OSErrors)
        print(f"nutsedge sim-sprayer: cannot listen on {a.url!r}: {exc}", file=sys.stderr)
        return 3
    motion.start()
    print(
        f"sim-sprayer: listening on {a.url}, cart driving ({profile.to_knots()})", file=sys.stderr, flush=True
    )
    deadline = time.monotonic() + a.duration_s if a.duration_s > 0 else None
    try:
        while not stop.wait(0.1):
            if deadline is not None and time.monotonic() >= deadline:
                break
    finally:
        t_end = sprayer.now_s()
        sprayer.close()
    bar_x_end = motion.position_at_s(t_end) + bar.x_cart_m
    region = ScoreRegion(
        x_range_m=(max(a.start_x_m + a.camera_near_m, 0.0), min(bar_x_end, field_map.length_m)),
        y_range_m=(
            max(bar.y_range_m[0], -field_map.width_m / 2),
            min(bar.y_range_m[1], field_map.width_m / 2),
        ),
    )
    score, sprays = score_sprayer(sprayer, field_map=field_map, region=region, until_s=t_end)
    print(score.table())
    if a.score_out:
        paths = write_score(
            a.score_out,
            score=score,
            sprays=sprays,
            targets=sprayer.targets(),
            field_map=field_map,
            extra={"profile": profile.to_knots(), "bar": bar.to_dict(), "t_end_s": t_end},
        )
        print(f"written {paths['json']} and {paths['png']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
