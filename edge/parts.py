"""Parts of the loop built from a ``Config``, in one place for the daemon, ``nutsedge doctor``, the
benchmarks and the simulator (issue 14): the camera model, the model, the frame source, the link
or relay, the recorder and the journal. Each builder reads the config once and returns a ready
part (or the value it needs); ``Parts.open`` opens them all for the daemon, mapping each failure
to a ``StartupError`` whose exit code says whether a restart can help."""

from __future__ import annotations

import dataclasses
import logging
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2

from calib.camera_file import load_camera
from calib.model import CameraModel, default_camera, uncalibrated_message
from edge.capture import CameraError, FrameGrabber, FrameSource, open_source, source_comes_back
from edge.config import Config
from edge.inference import SHIPPED_MODEL, InferenceEngine, ModelError
from edge.journal import JournalError, TargetJournal
from edge.mavlink.errors import LinkError
from edge.mavlink.link import MavLink
from edge.mavlink.relay import Nozzle, RelaySprayer
from edge.mavlink.signing import load_signing_key
from edge.recording import Recorder, parse_rerun_spec
from edge.rig import Rig

LOG = logging.getLogger("nutsedge.daemon")

EXIT_CONFIG = 2
"""A file the operator must fix: the config, the camera calibration, the signing key."""
EXIT_MODEL = 3
"""The model file is missing or does not hold the nutsedge contract."""
EXIT_UNAVAILABLE = 4
"""The camera or the link could not be opened (unplugged, not up yet): a restart may help.
deploy/nutsedge.service lists EXIT_CONFIG and EXIT_MODEL in ``RestartPreventExitStatus=`` and
restarts on this one."""
EXIT_JOURNAL_FAILED = 5
"""The target journal could no longer be written (a full disk): spraying stopped at once. Listed
in ``RestartPreventExitStatus=`` too: a restart cannot free the disk."""
LINK_HEALTHY_WAIT_S = 5.0
"""How long start-up waits for the autopilot's heartbeat before going on (targets wait for it)."""


class StartupError(RuntimeError):
    """Something the daemon needs is missing or broken; nothing was sprayed.

    ``exit_code`` says whether retrying can help (``EXIT_UNAVAILABLE``) or a person must fix a
    file first (``EXIT_CONFIG``, ``EXIT_MODEL``)."""

    def __init__(self, message: str, *, exit_code: int) -> None:
        super().__init__(message)
        self.exit_code = exit_code


def build_camera(cfg: Config) -> CameraModel:
    """The calibrated camera of ``camera.calibration`` at the configured size, else the nominal
    one, said once in the log (event ``uncalibrated_camera``)."""
    size = (cfg.camera.width_px, cfg.camera.height_px)
    if cfg.camera.calibration:
        return load_camera(cfg.camera.calibration, image_size_wh=size)
    cam = default_camera(size, camera_xy_cart_m=(cfg.camera.default_x_m, 0.0), warn=False)
    message = uncalibrated_message(cam, source="default_camera")
    if message is not None:
        LOG.warning(message, extra={"event": "uncalibrated_camera"})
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


def build_rig(cfg: Config, *, realtime: bool) -> Rig | None:
    """The simulator rig when the config names a simulated camera or link (``sim:...``,
    ``link.url = "sim"``), else None. Imported here only: the loop itself knows no simulator."""
    from edge.sim.rig import SimRig

    return SimRig.from_config(cfg, realtime=realtime)


def open_frame_source(cfg: Config, camera: CameraModel, *, realtime: bool, rig: Rig | None) -> FrameSource:
    """The configured frame source: the rig's camera, else ``camera.source`` (CameraError)."""
    own = rig.open_camera(camera) if rig is not None else None
    if own is not None:
        return own
    return open_source(cfg.camera.source, camera=camera, fps=cfg.camera.fps, realtime=realtime)


def build_grabber(cfg: Config, camera: CameraModel, source: FrameSource) -> FrameGrabber:
    """The grabber thread over ``source`` (not started); a device or stream is reopened when lost."""
    reopen = None
    if source_comes_back(cfg.camera.source):

        def reopen() -> FrameSource:
            return open_source(cfg.camera.source, camera=camera, fps=cfg.camera.fps)

    return FrameGrabber(
        source=source,
        size_wh=camera.image_size_wh,
        reopen=reopen,
        retry_initial_s=cfg.camera.retry_initial_s,
        retry_max_s=cfg.camera.retry_max_s,
        nominal_period_s=1.0 / cfg.camera.fps,
    )


def build_link(cfg: Config, *, url: str, signing_key: bytes | None) -> MavLink:
    """The MAVLink link to ``url`` (started); raises LinkError, OSError or ValueError."""
    return MavLink(
        url=url,
        system_id=cfg.link.system_id,
        baud=cfg.link.baud,
        signing_key=signing_key,
        heartbeat_timeout_s=cfg.link.heartbeat_timeout_s,
    ).start()


def wait_until_healthy(link: MavLink, timeout_s: float, stop: threading.Event | None = None) -> bool:
    """Declare the pipeline healthy and wait up to ``timeout_s`` for the autopilot's heartbeat
    (``stop``: an Event that ends the wait early); whether the link is healthy."""
    link.set_pipeline_healthy(True)
    deadline = time.monotonic() + timeout_s
    while not link.healthy and time.monotonic() < deadline and not (stop and stop.is_set()):
        time.sleep(0.05)
        link.set_pipeline_healthy(True)
    return link.healthy


@dataclass
class Parts:
    """The daemon's parts; ``open`` fills them in order, so after a failed start the ones that
    opened are there to be closed."""

    journal: TargetJournal | None = None
    camera: CameraModel | None = None
    model: Path | None = None
    engine: InferenceEngine | None = None
    rig: Rig | None = None
    grabber: FrameGrabber | None = None
    link_url: str = ""
    link: MavLink | None = None
    relay: RelaySprayer | None = None
    recorder: Recorder | None = None

    def open(
        self,
        cfg: Config,
        run_dir: Path,
        *,
        realtime: bool,
        engine: InferenceEngine | None = None,
        rig: Rig | None = None,
    ) -> None:
        """Open every part of ``cfg`` (``engine`` / ``rig`` given: those instead of the configured
        model / the config's simulator rig); raises StartupError, nothing sprayed."""
        try:
            run_dir.mkdir(parents=True, exist_ok=True)
            self.journal = TargetJournal(run_dir / "targets.jsonl")
        except (OSError, JournalError) as exc:
            raise StartupError(f"run folder {run_dir}: {exc}", exit_code=EXIT_CONFIG) from exc
        try:
            self.camera = camera = build_camera(cfg)
        except (ValueError, OSError, cv2.error) as exc:  # CalibrationError is a ValueError
            raise StartupError(f"camera calibration: {exc}", exit_code=EXIT_CONFIG) from exc
        self.model = model_path(cfg)
        asked = score_threshold(cfg)
        try:
            self.engine = (
                engine
                if engine is not None
                else InferenceEngine(model_path=self.model, threads=cfg.model.threads, score_threshold=asked)
            )
        except ModelError as exc:
            raise StartupError(f"model: {exc}", exit_code=EXIT_MODEL) from exc
        floor = getattr(self.engine, "graph_score_floor", None)
        if asked is not None and floor is not None and asked < floor:
            raise StartupError(
                f"model.score_threshold = {asked:g} is below {floor:g}, the score under which {self.model} "
                "drops detections inside its graph (metadata nutsedge.postprocess.box_score_thresh_in_graph), "
                f'so it would find no more plants; set model.score_threshold to at least {floor:g} (or "model"), '
                f"or export the model again with `nutsedge export MODEL.onnx --config CONFIG.toml --box-score-thresh {asked:g}`",
                exit_code=EXIT_CONFIG,
            )
        self.rig = rig if rig is not None else build_rig(cfg, realtime=realtime)
        try:
            source = open_frame_source(cfg, camera, realtime=realtime, rig=self.rig)
        except CameraError as exc:
            raise StartupError(f"camera: {exc}", exit_code=EXIT_UNAVAILABLE) from exc
        self.grabber = build_grabber(cfg, camera, source)
        key_path = signing_key_path(cfg)
        try:
            key = load_signing_key(key_path) if key_path else None
        except LinkError as exc:
            raise StartupError(f"link.signing_key: {exc}", exit_code=EXIT_CONFIG) from exc
        self.link_url = (self.rig.open_autopilot(key) if self.rig is not None else None) or cfg.link.url
        try:
            self.link = build_link(cfg, url=self.link_url, signing_key=key)
        except (LinkError, OSError, ValueError) as exc:  # LinkError wraps pymavlink's own errors
            raise StartupError(f"link {self.link_url}: {exc}", exit_code=EXIT_UNAVAILABLE) from exc
        if cfg.link.mode == "relay":
            # ArduPilot sprayer: per-nozzle relay commands timed from ground speed instead of
            # target messages; nozzles evenly across the sprayer's reach at the cart origin.
            self.relay = RelaySprayer(link=self.link, nozzles=relay_nozzles(cfg), nozzle_x_cart_m=0.0).start()
        self.recorder = build_recorder(cfg, run_dir)
        self.recorder.log_camera(camera)

    # -- closing, in the daemon's order ---------------------------------------------------------

    def stop_spraying(self) -> dict[str, Any]:
        """Close the relay's valves, then the link (no heartbeat, no targets) and the camera;
        what the link rejected over the run (``link_rejects``)."""
        out: dict[str, Any] = {}
        if self.relay is not None:
            self.relay.close()  # closes any open valve while the link is still up
        if self.link is not None:
            self.link.set_pipeline_healthy(False)
            out["link_rejects"] = dataclasses.asdict(self.link.rejects())
            self.link.close()
        if self.grabber is not None:
            self.grabber.close()
        return out

    def finish_rig(
        self, *, first_capture_ns: int | None, last_capture_ns: int | None, run_dir: Path
    ) -> dict[str, Any]:
        """The rig's score of the run (``spray_score``, before the recorder closes), then the rig closed."""
        if self.rig is None:
            return {}
        assert self.camera is not None  # the rig is built after the camera
        score = self.rig.finish(
            first_capture_ns=first_capture_ns,
            last_capture_ns=last_capture_ns,
            camera=self.camera,
            run_dir=run_dir,
            recorder=self.recorder,
        )
        self.rig.close()
        return {} if score is None else {"spray_score": score}

    def close_journal(self) -> JournalError | None:
        """Close the journal (its last lines durable); the error when the disk refused them."""
        if self.journal is None:
            return None
        try:
            self.journal.close()
        except JournalError as exc:
            return exc
        return None

    def close_files(self) -> dict[str, Any]:
        """Close the recording; where the journal and the recording are, and the camera's drops."""
        out: dict[str, Any] = {}
        if self.journal is not None:
            out["journal"] = str(self.journal.path)
        if self.recorder is not None:
            self.recorder.close()
            out["recording"] = [str(path) for path in self.recorder.paths]
            paused = self.recorder.status().paused_reason
            if paused is not None:
                out["recording_paused"] = paused
        if self.grabber is not None:
            out["camera_drops"] = {
                **dict(self.grabber.stats.dropped),
                "replaced": self.grabber.stats.replaced,
            }
            out["camera_waits_for_fresh"] = self.grabber.stats.waited_for_fresh
        return out
