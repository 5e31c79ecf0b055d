"""Config overrides of a loopback test daemon (the test model has random weights)."""

from __future__ import annotations

from pathlib import Path

from edge.daemon import Daemon
from edge.mavlink.sim_autopilot import SimAutopilot
from edge.sim.rig import SimRig


def daemon_overrides(
    model: Path, run_dir: Path, *extra: str, frame_wh: tuple[int, int] | None = None
) -> list[str]:
    """Overrides that make every detection a target, record to ``run_dir/rec.rrd`` and log text;
    ``frame_wh``: a smaller simulated camera (less CPU); ``extra`` come last and win."""
    camera = [] if frame_wh is None else [f"camera.width_px={frame_wh[0]}", f"camera.height_px={frame_wh[1]}"]
    return [
        f'model.path="{model}"',
        "model.threads=1",
        *camera,
        "sim.realtime=false",
        "targets.min_confidence=0.0",
        "targets.latency_budget_ms=10000",
        "targets.reach_y_m=[-5.0, 5.0]",
        "targets.min_x_m=-5.0",
        f'rerun.spec="save:{run_dir / "rec.rrd"}"',
        "run.log_json=false",
        *extra,
    ]


def autopilot(d: Daemon) -> SimAutopilot:
    """The simulated autopilot of a daemon on ``link.url = "sim"`` (started)."""
    found = started_autopilot(d)
    assert found is not None, "the daemon has no simulated autopilot (link.url = sim, started)"
    return found


def started_autopilot(d: Daemon) -> SimAutopilot | None:
    """The simulated autopilot, or None when the daemon did not get as far as starting it."""
    rig = d.parts.rig
    return rig.autopilot if isinstance(rig, SimRig) else None
