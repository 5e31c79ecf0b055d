"""Parts of the loop built from a ``Config``, in one place for the daemon, ``nutsedge doctor`` and
the benchmarks: the camera model, the model file, the signing key's path, the relay nozzles and
the recorder. Each reads the config once and returns a ready part (or the value it needs); the
caller maps failures to its own errors (the daemon's ``StartupError``, doctor's FAIL line)."""

from __future__ import annotations

import logging
import warnings
from pathlib import Path

from calib.camera_file import load_camera
from calib.model import CameraModel, UncalibratedCameraWarning, default_camera
from edge.config import Config
from edge.inference import SHIPPED_MODEL
from edge.mavlink.relay import Nozzle
from edge.recording import Recorder, parse_rerun_spec

LOG = logging.getLogger("nutsedge.daemon")


def build_camera(cfg: Config) -> CameraModel:
    """The calibrated camera of ``camera.calibration`` at the configured size, else the nominal
    one (with a logged warning, event ``uncalibrated_camera``)."""
    size = (cfg.camera.width_px, cfg.camera.height_px)
    if cfg.camera.calibration:
        return load_camera(cfg.camera.calibration, image_size_wh=size)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", UncalibratedCameraWarning)
        cam = default_camera(size, camera_xy_cart_m=(cfg.camera.default_x_m, 0.0))
    for w in caught:
        LOG.warning("%s", w.message, extra={"event": "uncalibrated_camera"})
    return cam


def model_path(cfg: Config) -> Path:
    """``model.path``, or the shipped model when it is empty."""
    return Path(cfg.model.path) if cfg.model.path else SHIPPED_MODEL


def score_threshold(cfg: Config) -> float | None:
    """``model.score_threshold``; None: the one the model file carries ("model")."""
    return None if cfg.model.score_threshold == "model" else float(cfg.model.score_threshold)


def signing_key_path(cfg: Config) -> Path | None:
    """``link.signing_key`` as a path; None: an unsigned link."""
    return Path(cfg.link.signing_key) if cfg.link.signing_key else None


def relay_nozzles(cfg: Config) -> list[Nozzle]:
    """``link.relay_nozzles`` nozzles evenly across the sprayer's reach (``targets.reach_y_m``),
    relay instances 0.. from the left."""
    lo, hi = cfg.targets.reach_y_m
    n = cfg.link.relay_nozzles
    half = (hi - lo) / (2 * n)
    return [Nozzle(relay_instance=i, y_cart_m=lo + half * (2 * i + 1), half_width_m=half) for i in range(n)]


def build_recorder(cfg: Config, run_dir: Path) -> Recorder:
    """The Rerun recorder of ``[rerun]`` (``default``: a rotating file under ``run_dir``)."""
    return Recorder(
        spec=parse_rerun_spec(cfg.rerun.spec, run_dir=run_dir),
        run_dir=run_dir,
        jpeg_quality=cfg.rerun.jpeg_quality,
        image_scale=cfg.rerun.image_scale,
        image_every_n=cfg.rerun.image_every_n,
        rotate_mb=cfg.rerun.rotate_mb,
        max_files=cfg.rerun.max_files or None,
        min_free_mb=cfg.rerun.min_free_mb,
        max_total_mb=cfg.rerun.max_total_mb,
    )
