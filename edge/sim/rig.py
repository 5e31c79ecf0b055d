"""The simulator rig (issue 14): everything simulated that ``nutsedge run``, the benchmarks and the
tests put around the production loop, in one object the daemon sees only as an ``edge.rig.Rig``.

- ``camera.source = "sim:FIELD"``: the simulated camera over the field (``edge.sim.camera``);
- ``link.url = "sim"``: a loopback MAVLink peer, the scoring sprayer (``edge.sim.sprayer``) when
  the camera is simulated too and the strip is driven once, else a plain ``SimAutopilot``;
- with both, one shared ``CartMotion`` (one clock, one cart: issue 8), started just before the
  first frame, the field's true plants on the Rerun map, and after the run the sprays scored
  against the field's truth (``score.json``, ``score.png``; ``edge.sim.score``).

``SimRig.from_config(cfg)`` returns None when the config names no simulated part.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

from calib.model import CameraModel
from edge.capture import CameraError, FrameSource, is_sim_source
from edge.config import Config
from edge.field import DEFAULT_FIELD, Field, load_field
from edge.mavlink.sim_autopilot import SimAutopilot
from edge.recording import Recorder
from edge.sim.camera import SimCamera
from edge.sim.motion import CartMotion, SpeedProfile
from edge.sim.nozzles import NozzleBar
from edge.sim.score import ScoreRegion, seen_region, write_score
from edge.sim.sprayer import ScoringSprayer, score_sprayer

SIM_LINK_URL = "sim"
"""``link.url`` naming the simulated autopilot."""


def sim_field_path(spec: str) -> Path:
    """The field file a ``sim:`` source names (``sim:`` / ``sim:default``: the demo field)."""
    target = spec[4:]
    return DEFAULT_FIELD if target in ("", "default") else Path(target)


def open_sim_camera(
    spec: str,
    *,
    camera: CameraModel,
    cfg: Config,
    realtime: bool,
    cart_x_at_mono_ns: Callable[[int], float] | None = None,
) -> SimCamera:
    """The simulated camera of a ``sim:`` source under ``[sim]``; CameraError names a missing field."""
    path = sim_field_path(spec)
    if not path.exists():
        raise CameraError(f"{spec}: no field file at {path}; make one with `nutsedge synth field --out DIR`")
    return SimCamera(
        field_map=load_field(path),
        camera=camera,
        fps=cfg.camera.fps,
        speed_mps=cfg.sim.speed_mps,
        start_x_m=cfg.sim.start_x_m,
        exposure_ms=cfg.sim.exposure_ms,
        exposure_noise=cfg.sim.exposure_noise,
        realtime=realtime,
        cart_x_at_mono_ns=cart_x_at_mono_ns,
        laps=cfg.sim.laps,
    )


class SimRig:
    """The simulated camera and / or autopilot of one run (see the module docstring)."""

    def __init__(self, *, cfg: Config, realtime: bool, motion: CartMotion | None = None) -> None:
        """``motion``: the shared cart's speed profile (default: constant ``sim.speed_mps`` from
        ``sim.start_x_m``); used only when both the camera and the link are simulated and
        ``sim.laps == 1``."""
        self.cfg = cfg
        self.realtime = realtime
        self.owns_camera = is_sim_source(cfg.camera.source)
        self.owns_link = cfg.link.url == SIM_LINK_URL
        shared = self.owns_camera and self.owns_link and cfg.sim.laps == 1
        self.motion: CartMotion | None = None
        if shared:
            self.motion = motion or CartMotion(
                profile=SpeedProfile.constant(cfg.sim.speed_mps), start_x_m=cfg.sim.start_x_m
            )
        self.field: Field | None = None
        self.autopilot: SimAutopilot | None = None
        """The loopback MAVLink peer (a ``ScoringSprayer`` on the shared cart)."""
        self._field_to_map_m: float | None = None

    @classmethod
    def from_config(cls, cfg: Config, *, realtime: bool, motion: CartMotion | None = None) -> SimRig | None:
        """The rig of ``cfg``, or None when neither the camera nor the link is simulated."""
        rig = cls(cfg=cfg, realtime=realtime, motion=motion)
        return rig if rig.owns_camera or rig.owns_link else None

    # -- what the loop asks of it ------------------------------------------------------------

    def open_camera(self, camera: CameraModel) -> FrameSource | None:
        """The simulated camera (None when the camera is a real one); raises CameraError."""
        if not self.owns_camera:
            return None
        sim = open_sim_camera(
            self.cfg.camera.source,
            camera=camera,
            cfg=self.cfg,
            realtime=self.realtime,
            cart_x_at_mono_ns=self.motion.position_m if self.motion else None,
        )
        self.field = sim.field
        return sim

    def open_autopilot(self, signing_key: bytes | None) -> str | None:
        """Start the simulated autopilot and return the URL the link reaches it at (None when
        the link is a real one)."""
        if not self.owns_link:
            return None
        if self.motion is not None:
            lo, hi = self.cfg.targets.reach_y_m
            self.autopilot = ScoringSprayer(
                url="udpin:127.0.0.1:0",
                motion=self.motion,
                bar=NozzleBar.evenly(count=8, width_m=hi - lo, centre_y_m=(lo + hi) / 2),
                signing_key=signing_key,
            ).start()
        else:
            self.autopilot = SimAutopilot(
                url="udpin:127.0.0.1:0", ground_speed_mps=self.cfg.sim.speed_mps, signing_key=signing_key
            ).start()
        return self.autopilot.peer_url

    def start(self) -> None:
        """The cart starts to move (just before the camera's first frame)."""
        if self.motion is not None:
            self.motion.start()

    def on_frame(self, recorder: Recorder, *, t_capture_ns: int, s_capture_m: float) -> None:
        """At the first frame on the shared cart: the field's true plants on the Rerun map,
        whose x is the odometry (m travelled), so ``field x - map x`` is fixed then."""
        if self._field_to_map_m is not None or self.field is None or self.motion is None:
            return
        self._field_to_map_m = off = self.motion.position_m(t_capture_ns) - s_capture_m
        recorder.log_field_map(
            plants_xy_m=[(p.center_m[0] - off, p.center_m[1]) for p in self.field.plants],
            x_range_m=(-off, self.field.length_m - off),
            y_range_m=(-self.field.width_m / 2, self.field.width_m / 2),
        )

    def scored_region(
        self, camera: CameraModel, *, cart_x_first_m: float, cart_x_last_m: float
    ) -> ScoreRegion:
        """The part of the strip the camera saw between two cart positions (field x, m)."""
        assert isinstance(self.autopilot, ScoringSprayer) and self.field is not None
        return seen_region(
            cart_x_first_m=cart_x_first_m,
            cart_x_last_m=cart_x_last_m,
            footprint_cart_m=camera.footprint_cart_m(),
            bar_y_range_m=self.autopilot.bar.y_range_m,
            field_length_m=self.field.length_m,
            margin_m=0.05,
        )

    def finish(
        self,
        *,
        first_capture_ns: int | None,
        last_capture_ns: int | None,
        camera: CameraModel,
        run_dir: Path,
        recorder: Recorder | None,
    ) -> dict[str, Any] | None:
        """After the run, on the shared cart: what was sprayed against the field's truth over
        the part of the strip seen (``score.json`` and ``score.png`` in ``run_dir``, the sprays
        on the Rerun map); its headline figures, or None when nothing was scored."""
        sprayer = self.autopilot
        if not isinstance(sprayer, ScoringSprayer) or self.field is None or self.motion is None:
            return None
        if first_capture_ns is None or last_capture_ns is None:
            return None
        region = self.scored_region(
            camera,
            cart_x_first_m=self.motion.position_m(first_capture_ns),
            cart_x_last_m=self.motion.position_m(last_capture_ns),
        )
        score, sprays = score_sprayer(sprayer, field_map=self.field, region=region, until_s=math.inf)
        if recorder is not None and self._field_to_map_m is not None and sprays:
            off = self._field_to_map_m
            recorder.log_sprays([(sp.x0_m - off, sp.x1_m - off, sp.y0_m, sp.y1_m) for sp in sprays])
        write_score(run_dir, score=score, sprays=sprays, targets=sprayer.targets(), field_map=self.field)
        return score.headline()

    def close(self) -> None:
        if self.autopilot is not None:
            self.autopilot.close()
