"""The closed loop with an oracle detector (the field's true plants as perfect instances): the
daemon -> MAVLink -> scoring sprayer chain then hits every plant in view, so what it misses or
how far it aims off is the cost of the geometry and timing alone (camera model, pixel to
ground, association, the time base, nozzle timing)."""

from __future__ import annotations

import time
from pathlib import Path
from typing import cast

import pytest

from edge.config import load_config
from edge.daemon import Daemon
from edge.field import DEFAULT_FIELD, load_field
from edge.inference import InferenceEngine
from edge.parts import build_camera
from edge.sim.drive import drive_strip
from edge.sim.motion import CartMotion, SpeedProfile
from edge.sim.oracle import OracleDetector
from edge.sim.rig import SimRig
from edge.sim.score import SprayScore, write_score


def closed_loop(
    tmp_path: Path, *, mode: str, speed_mps: float, start_x_m: float, end_x_m: float
) -> SprayScore:
    cfg = load_config(
        None,
        [
            "camera.width_px=600",  # half the default resolution: the same footprint, 4x cheaper
            "camera.height_px=400",
            "camera.fps=10",
            "sim.realtime=true",
            'rerun.spec="off"',
            "run.log_json=false",
            "model.threads=1",
            # Geometry, not speed: a loaded 2-core machine may take a few hundred ms a frame; the
            # latency budget must not drop the targets this test is about.
            "targets.latency_budget_ms=3000",
        ],
    )
    field_map = load_field(DEFAULT_FIELD)
    motion = CartMotion(profile=SpeedProfile.constant(speed_mps), start_x_m=start_x_m)
    camera = build_camera(cfg)
    oracle = OracleDetector(field_map=field_map, camera=camera, motion=motion, mode=mode)  # type: ignore[arg-type]
    rig = SimRig(cfg=cfg, realtime=cfg.sim.realtime, motion=motion)
    daemon = Daemon(
        config=cfg,
        run_dir=tmp_path / "run",
        engine=cast(InferenceEngine, oracle),
        rig=rig,
    )
    run = drive_strip(daemon, rig, start_x_m=start_x_m, end_x_m=end_x_m)
    summary, score, sprays, sprayer = run.summary, run.score, run.sprays, run.sprayer
    assert summary["stop_reason"] == "strip length", summary
    write_score(
        tmp_path / "score", score=score, sprays=sprays, targets=sprayer.targets(), field_map=field_map
    )
    print(
        f"oracle {mode} at {speed_mps} m/s, {summary['frames']} frames, {summary['fps']} fps\n{score.table()}"
    )
    return score


def test_oracle_hits_every_plant_in_view(tmp_path: Path) -> None:
    score = closed_loop(tmp_path, mode="point", speed_mps=0.7, start_x_m=0.9, end_x_m=2.5)
    assert score.plants_counted >= 5  # plants at 1.33, 1.47, 1.71, 2.11, 2.37, 2.39 ... m
    assert score.hit == score.plants_counted, score.table()
    assert score.false_sprays == 0 and score.false_targets == 0 and score.late_targets == 0
    # Exact centres (p50 ~0.01 cm); the tail is the daemon's odometer, which integrates the
    # autopilot's 10 Hz speed reports and lags the cart for ~0.1 s after it starts moving.
    assert score.position_error_cm_p50 is not None and score.position_error_cm_p50 <= 0.3, score.table()
    assert score.position_error_cm_p95 is not None and score.position_error_cm_p95 <= 2.0, score.table()
    assert score.herbicide_pct is not None and score.herbicide_pct < 10.0
    assert (tmp_path / "score" / "score.png").exists()


def test_oracle_through_the_skeleton_decoder_still_hits(tmp_path: Path) -> None:
    score = closed_loop(tmp_path, mode="skeleton", speed_mps=0.7, start_x_m=0.9, end_x_m=2.5)
    assert score.plants_counted >= 5
    assert score.hit_rate is not None and score.hit_rate >= 0.85, score.table()
    assert score.position_error_cm_p50 is not None and score.position_error_cm_p50 <= 1.5, score.table()


if __name__ == "__main__":
    pytest.main([__file__, "-s"])


def test_sim_camera_renders_the_shared_clock_position() -> None:
    import warnings

    import numpy as np

    from calib.model import UncalibratedCameraWarning, default_camera
    from edge.sim.camera import SimCamera

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UncalibratedCameraWarning)
        camera = default_camera((300, 200), camera_xy_cart_m=(0.3, 0.0))
    motion = CartMotion(profile=SpeedProfile.from_knots([(0.0, 0.5), (0.2, 2.0)]), start_x_m=1.0)
    field_map = load_field(DEFAULT_FIELD)
    sim = SimCamera(
        field_map=field_map,
        camera=camera,
        fps=50,
        speed_mps=99.0,
        realtime=False,
        exposure_noise=0.0,
        cart_x_at_mono_ns=motion.position_m,
    )
    still = sim.read()
    assert still is not None and sim.cart_x_m_of_frame(still.index) == 1.0  # not started: the cart stands
    motion.start()
    time.sleep(0.25)
    frame = sim.read()
    assert frame is not None
    assert sim.cart_x_m_of_frame(frame.index) == pytest.approx(motion.position_m(frame.t_mono_ns), abs=1e-9)
    assert (
        sim.cart_x_m_of_frame(frame.index) > 1.0 + 0.5 * 0.2
    )  # past the first knot: the profile, not speed_mps
    # The image is the field at that position (no noise here): sampled at the truth position it
    # matches far better than 2 cm further on.
    img = field_map.load_image()
    us, vs = np.meshgrid(np.arange(20, 280, 10), np.arange(20, 180, 10))
    uv = np.stack([us.ravel(), vs.ravel()], 1).astype(np.float64)
    ground = camera.pixel_to_ground(uv)
    got = frame.image_rgb[vs.ravel(), us.ravel(), 1].astype(float)

    def sampled(x_m: float) -> np.ndarray:
        px = field_map.field_to_image_px(np.stack([ground[:, 0] + x_m, ground[:, 1]], 1))
        return img[px[:, 1].astype(int), px[:, 0].astype(int), 1].astype(float)

    x = sim.cart_x_m_of_frame(frame.index)
    assert np.abs(got - sampled(x)).mean() < 0.5 * np.abs(got - sampled(x + 0.02)).mean()
