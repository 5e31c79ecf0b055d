"""The on-cart loop (DESIGN.md "The edge loop"): frames in, spray targets out.

capture -> preprocess -> onnxruntime -> paste masks -> decode skeletons -> plant centre ->
pixel to ground (calib) -> associate with earlier sightings -> MAVLink -> journal and Rerun.

Fail closed: no target leaves before the camera, the model and the link are healthy; a frame
older than its latency budget sends nothing; losing the autopilot's heartbeat stops spraying
(the link refuses); SIGTERM / SIGINT stop spraying, flush the journal and the recording, and
exit 0. ``Daemon`` is a loop with ``start / step / close`` (``run`` drives it).
"""

from __future__ import annotations

import dataclasses
import json
import logging
import os
import signal
import threading
import time
from collections import Counter, deque
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType
from typing import Any

import cv2
import numpy as np

from edge.capture import (
    CameraError,
    Frame,
    FrameGrabber,
    SimCamera,
    is_sim_source,
    open_source,
    source_comes_back,
)
from edge.config import Config
from edge.field import Field
from edge.inference import InferenceEngine, ModelError, ModelHealth, ModelOutputError
from edge.journal import JournalEntry, JournalError, TargetJournal
from edge.logs import RateLimitedLog
from edge.mavlink.errors import LinkError
from edge.mavlink.link import TARGET_FLAG_NEW, TARGET_FLAG_UPDATE, MavLink, SendResult, SprayTarget
from edge.mavlink.relay import RelaySprayer
from edge.mavlink.sim_autopilot import SimAutopilot
from edge.parts import (
    build_camera,
    build_recorder,
    model_path,
    relay_nozzles,
    score_threshold,
    signing_key_path,
)
from edge.recording import Recorder, RecorderLogHandler
from edge.sdnotify import Notifier
from edge.sim.motion import CartMotion, SpeedProfile
from edge.sim.nozzles import NozzleBar
from edge.sim.sprayer import ScoringSprayer
from edge.skeleton import decode_instance
from edge.targets import Associator, Odometer, Update, drop_reason, grounded_sightings, plant_centres_px

LOG = logging.getLogger("nutsedge.daemon")
STATS_WINDOW = 10_000
"""Frames the latency percentiles of the summary are taken over."""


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
RUN_FILES = ("targets.jsonl", "summary.json")
"""What marks a folder as holding an earlier run (with any ``*.rrd``)."""


class StartupError(RuntimeError):
    """Something the daemon needs is missing or broken; nothing was sprayed.

    ``exit_code`` says whether retrying can help (``EXIT_UNAVAILABLE``) or a person must fix a
    file first (``EXIT_CONFIG``, ``EXIT_MODEL``)."""

    def __init__(self, message: str, *, exit_code: int) -> None:
        super().__init__(message)
        self.exit_code = exit_code


class RunDirError(ValueError):
    """The run folder cannot be used (a file, not writable, or holding an earlier run)."""


def prepare_run_dir(run_dir: Path, *, continue_run: bool) -> None:
    """Create ``run_dir`` and check it is writable; refuse one that holds an earlier run unless
    ``continue_run`` (then the journal is appended to and the recording goes on in new files).
    Raises RunDirError saying what is wrong and what to do."""
    if run_dir.exists() and not run_dir.is_dir():
        raise RunDirError(f"--run-dir {run_dir}: exists and is not a folder; give a folder path")
    try:
        run_dir.mkdir(parents=True, exist_ok=True)
        probe = run_dir / f".nutsedge-write-test-{os.getpid()}"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as exc:
        raise RunDirError(
            f"--run-dir {run_dir}: cannot create or write there ({exc.strerror or exc}); "
            "give a folder this user can write"
        ) from exc
    earlier = [name for name in RUN_FILES if (run_dir / name).exists()] + sorted(
        p.name for p in run_dir.glob("*.rrd")
    )
    if earlier and not continue_run:
        raise RunDirError(
            f"--run-dir {run_dir}: holds an earlier run ({', '.join(earlier[:4])}); give a new "
            "folder, or add --continue to append to that run"
        )


def write_json_atomic(path: Path, obj: Any) -> None:
    """Write JSON to ``path`` through a temporary file and a rename: the file is either the
    old one or the whole new one, never empty or cut (a full disk). Raises OSError."""
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        with open(tmp, "w") as f:
            f.write(json.dumps(obj, indent=1))
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except OSError:
        tmp.unlink(missing_ok=True)
        raise


@dataclass
class RunStats:
    frames: int = 0
    last_frame_index: int = -1
    first_capture_ns: int | None = None
    last_capture_ns: int | None = None
    detections: int = 0
    plants: int = 0
    sent: int = 0
    dropped: Counter[str] = field(default_factory=Counter)
    model_output_dropped: Counter[str] = field(default_factory=Counter)
    """Frames whose model output failed ``edge.inference.check_outputs``, by reason."""
    latency_ms: deque[float] = field(default_factory=lambda: deque(maxlen=STATS_WINDOW))
    """The last STATS_WINDOW frames (a daemon runs for days: bounded, so memory stays flat)."""
    stage_ms: dict[str, deque[float]] = field(default_factory=dict)
    t_start: float = field(default_factory=time.monotonic)

    def processing_fps(self) -> float:
        """Frames processed per second of camera time (first to last frame processed)."""
        if self.first_capture_ns is None or self.last_capture_ns is None or self.frames < 2:
            return 0.0
        return (self.frames - 1) / max((self.last_capture_ns - self.first_capture_ns) / 1e9, 1e-9)

    def summary(self) -> dict[str, Any]:
        dt = max(time.monotonic() - self.t_start, 1e-9)
        lat = np.array(self.latency_ms) if self.latency_ms else np.zeros(1)
        return {
            "frames": self.frames,
            "last_frame_index": self.last_frame_index,
            "fps": round(self.processing_fps(), 2),
            "detections": self.detections,
            "plants": self.plants,
            "targets_sent": self.sent,
            "targets_dropped": dict(self.dropped),
            "model_output_dropped": dict(self.model_output_dropped),
            "latency_ms_p50": round(float(np.percentile(lat, 50)), 1),
            "latency_ms_p95": round(float(np.percentile(lat, 95)), 1),
            "stage_ms_p50": {k: round(float(np.median(v)), 2) for k, v in self.stage_ms.items() if v},
            "seconds": round(dt, 1),
        }


class Daemon:
    """``Daemon(config=cfg, run_dir=Path(...)).run()`` -> summary dict."""

    def __init__(
        self,
        *,
        config: Config,
        run_dir: Path,
        realtime: bool | None = None,
        engine: InferenceEngine | None = None,
        cart_motion: CartMotion | None = None,
    ):
        """``engine`` replaces the configured model (benchmarks drive the same loop with others).

        ``cart_motion``: the simulated cart's speed profile (default: constant ``sim.speed_mps``
        from ``sim.start_x_m``); used when the camera is ``sim:`` and the link ``"sim"``, where the
        simulated camera and the scoring sprayer share it (one clock, one cart: issue 8)."""
        self.cfg = config
        self.run_dir = run_dir
        self.realtime = config.sim.realtime if realtime is None else realtime
        self.stats = RunStats()
        self._engine_override = engine
        self._cart_motion_override = cart_motion
        self.cart_motion: CartMotion | None = None
        self._stop = threading.Event()
        self.stop_reason = ""
        self.sim: SimAutopilot | None = None
        self.link: MavLink | None = None
        self.relay: RelaySprayer | None = None
        self.grabber: FrameGrabber | None = None
        self.recorder: Recorder | None = None
        self._log_handler: RecorderLogHandler | None = None
        self._field_to_map_m: float | None = None
        self.field: Field | None = None
        self.journal: TargetJournal | None = None
        self.odometer = Odometer()
        self.notifier = Notifier()
        self._camera_reported_ok = True  # READY=1 says "processing frames"
        self.associator = Associator(
            radius_m=config.targets.association_radius_m,
            confirm_hits=config.targets.confirm_hits,
            confirm_by_x_m=config.targets.confirm_by_x_m,
            central_off_centre=config.targets.central_off_centre,
        )
        self.model_health = ModelHealth()
        self._rate_log = RateLimitedLog(LOG, interval_s=10.0)
        self.exit_code = 0
        """0, or EXIT_JOURNAL_FAILED when the journal failed (``nutsedge run`` exits with it)."""
        self._first_frame: Frame | None = None
        self._rejects_logged = 0

    # -- lifecycle ---------------------------------------------------------------------------

    def start(self) -> None:
        """Open everything; raises StartupError (nothing sprayed) when a part is not usable."""
        cfg = self.cfg
        try:
            self.run_dir.mkdir(parents=True, exist_ok=True)
            self.journal = TargetJournal(self.run_dir / "targets.jsonl")
        except (OSError, JournalError) as exc:
            raise StartupError(f"run folder {self.run_dir}: {exc}", exit_code=EXIT_CONFIG) from exc
        try:
            self.camera = build_camera(cfg)
        except (ValueError, OSError, cv2.error) as exc:  # CalibrationError is a ValueError
            raise StartupError(f"camera calibration: {exc}", exit_code=EXIT_CONFIG) from exc
        model = model_path(cfg)
        if self._engine_override is not None:
            self.engine = self._engine_override
        else:
            try:
                self.engine = InferenceEngine(
                    model_path=model, threads=cfg.model.threads, score_threshold=score_threshold(cfg)
                )
            except ModelError as exc:
                raise StartupError(f"model: {exc}", exit_code=EXIT_MODEL) from exc
        # One pass over a simulated field with the simulated sprayer: one clock for both (issue 8).
        if is_sim_source(cfg.camera.source) and cfg.link.url == "sim" and cfg.sim.laps == 1:
            self.cart_motion = self._cart_motion_override or CartMotion(
                profile=SpeedProfile.constant(cfg.sim.speed_mps), start_x_m=cfg.sim.start_x_m
            )
        try:
            source = open_source(
                cfg.camera.source,
                camera=self.camera,
                fps=cfg.camera.fps,
                sim_speed_mps=cfg.sim.speed_mps,
                sim_start_x_m=cfg.sim.start_x_m,
                sim_exposure_ms=cfg.sim.exposure_ms,
                sim_exposure_noise=cfg.sim.exposure_noise,
                realtime=self.realtime,
                sim_cart_x_at_mono_ns=self.cart_motion.position_m if self.cart_motion else None,
                sim_laps=cfg.sim.laps,
            )
        except CameraError as exc:
            raise StartupError(f"camera: {exc}", exit_code=EXIT_UNAVAILABLE) from exc
        self.field = source.field if isinstance(source, SimCamera) else None
        reopen = None
        if source_comes_back(cfg.camera.source):

            def reopen() -> Any:
                return open_source(cfg.camera.source, camera=self.camera, fps=cfg.camera.fps)

        self.grabber = FrameGrabber(
            source=source,
            size_wh=self.camera.image_size_wh,
            reopen=reopen,
            retry_initial_s=cfg.camera.retry_initial_s,
            retry_max_s=cfg.camera.retry_max_s,
        )
        url = cfg.link.url
        key_path = signing_key_path(cfg)
        if url == "sim":
            from edge.mavlink.signing import load_signing_key

            try:
                key = load_signing_key(key_path) if key_path else None
            except LinkError as exc:
                raise StartupError(f"link.signing_key: {exc}", exit_code=EXIT_CONFIG) from exc
            if self.cart_motion is not None:
                lo, hi = cfg.targets.reach_y_m
                self.sim = ScoringSprayer(
                    url="udpin:127.0.0.1:0",
                    motion=self.cart_motion,
                    bar=NozzleBar.evenly(count=8, width_m=hi - lo, centre_y_m=(lo + hi) / 2),
                    signing_key=key,
                ).start()
            else:
                self.sim = SimAutopilot(
                    url="udpin:127.0.0.1:0", ground_speed_mps=cfg.sim.speed_mps, signing_key=key
                ).start()
            url = self.sim.peer_url
        try:
            self.link = MavLink(
                url=url,
                system_id=cfg.link.system_id,
                baud=cfg.link.baud,
                signing_key_path=key_path,
                heartbeat_timeout_s=cfg.link.heartbeat_timeout_s,
            ).start()
        except (LinkError, OSError, ValueError) as exc:  # LinkError wraps pymavlink's own errors
            raise StartupError(f"link {url}: {exc}", exit_code=EXIT_UNAVAILABLE) from exc
        if cfg.link.mode == "relay":
            # ArduPilot sprayer: per-nozzle relay commands timed from ground speed instead of
            # target messages; nozzles evenly across the sprayer's reach at the cart origin.
            self.relay = RelaySprayer(link=self.link, nozzles=relay_nozzles(cfg), nozzle_x_cart_m=0.0).start()
        self.recorder = build_recorder(cfg, self.run_dir)
        self.recorder.log_camera(self.camera)
        # The Python log lines (this loop, the link, the camera) go to the recording's log view too.
        self._log_handler = RecorderLogHandler(self.recorder)
        logging.getLogger().addHandler(self._log_handler)
        self.link.set_pipeline_healthy(True)
        deadline = time.monotonic() + 5.0
        while not self.link.healthy and time.monotonic() < deadline and not self._stop.is_set():
            time.sleep(0.05)
            self.link.set_pipeline_healthy(True)
        if not self.link.healthy:
            LOG.warning("link not healthy yet: %s; targets wait", "; ".join(self.link.health().reasons))
        if self.cart_motion is not None:
            self.cart_motion.start()  # the cart starts to move as the camera starts
        self.grabber.start()
        self._first_frame = self.grabber.latest(timeout_s=cfg.camera.first_frame_timeout_s)
        if self._first_frame is None:
            st = self.grabber.stats
            drops = ", ".join(f"{k} {v}" for k, v in sorted(st.dropped.items())) or "none"
            w, h = self.camera.image_size_wh
            raise StartupError(
                f"camera: {cfg.camera.source} gave no decodable {w}x{h} frame within "
                f"{cfg.camera.first_frame_timeout_s:g} s (frames read {st.frames}, dropped: {drops}"
                + (f"; last error: {st.last_error}" if st.last_error else "")
                + "); check the source, its files and camera.width_px / height_px",
                exit_code=EXIT_UNAVAILABLE,
            )
        self.notifier.ready("processing frames")
        LOG.info(
            "started",
            extra={
                "event": "started",
                "model": str(model),
                "source": cfg.camera.source,
                "link": url,
                "run_dir": str(self.run_dir),
            },
        )

    def request_stop(self, reason: str) -> None:
        self.stop_reason = self.stop_reason or reason
        self._stop.set()

    def install_signal_handlers(self) -> None:
        def on_signal(signum: int, _frame: FrameType | None) -> None:
            self.request_stop(signal.Signals(signum).name)

        signal.signal(signal.SIGTERM, on_signal)
        signal.signal(signal.SIGINT, on_signal)

    # -- one frame ---------------------------------------------------------------------------

    def step(self) -> bool:
        """Process the newest frame; False when the run is over."""
        assert self.grabber is not None and self.link is not None
        if self._stop.is_set():
            return False
        frame, self._first_frame = self._first_frame or self.grabber.latest(timeout_s=1.0), None
        camera_ok = self.grabber.healthy(max_age_s=max(2.0, 3.0 / self.cfg.camera.fps))
        # A camera or a model that is not healthy stops the heartbeat and every target (the link
        # refuses them).
        self.link.set_pipeline_healthy(camera_ok and self.model_health.healthy)
        self._report_camera(camera_ok)
        if frame is None:
            if self.grabber.ended:
                self.request_stop("end of source")
                return False
            LOG.warning("no frame from the camera", extra={"event": "camera_stall"})
            # The loop is alive while the grabber reconnects the camera (targets stay off), so it
            # feeds the watchdog: only a loop that hangs (model, decoder, a stuck call) trips it.
            # A lost autopilot does not stop it either: the link refuses targets by itself and a
            # restart would not bring the autopilot back.
            self.notifier.watchdog_if_due()
            return True
        try:
            self._process(frame)
        except JournalError as exc:
            self._journal_failed(exc)
            return False
        self._log_link_rejects()
        # The watchdog is fed by the loop itself, whatever the link or the camera say: a lost
        # autopilot or camera already stops spraying (the link refuses targets) and the loop
        # reconnects them; only a hung loop should be restarted.
        self.notifier.watchdog_if_due()
        max_frames = self.cfg.run.max_frames
        taken = self.stats.frames + sum(self.stats.model_output_dropped.values())
        if max_frames and taken >= max_frames:
            self.request_stop("max_frames")
            return False
        return True

    def _report_camera(self, camera_ok: bool) -> None:
        """STATUS= for systemd (``systemctl status``) on each change of the camera's health."""
        if camera_ok == self._camera_reported_ok:
            return
        self._camera_reported_ok = camera_ok
        self.notifier.status(
            "processing frames" if camera_ok else "camera lost: reconnecting, no targets until it is back"
        )

    def _journal_failed(self, exc: JournalError) -> None:
        """The journal can no longer keep its promise: stop spraying at once (the link refuses
        every target and stops heartbeating), say why, and stop; ``close`` flushes what it can.
        Exit status EXIT_JOURNAL_FAILED (5)."""
        assert self.link is not None
        self.link.set_pipeline_healthy(False)
        if self.relay is not None:
            self.relay.close()
        self.exit_code = EXIT_JOURNAL_FAILED
        LOG.error(
            "spraying stopped: %s. Free space on the run folder's disk (the recording yields to "
            "the journal: rerun.min_free_mb) and restart with --continue",
            exc,
            extra={"event": "journal_failed"},
        )
        self.request_stop(f"journal write failed: {exc}")

    def _log_link_rejects(self) -> None:
        """Rejected incoming link frames in the log (at most every 10 s, when there are new ones)."""
        assert self.link is not None
        r = self.link.rejects()
        if r.total <= self._rejects_logged:
            return
        if self._rate_log.log(
            logging.WARNING,
            "link_rejects",
            "link frames rejected since start: unsigned %d, bad signature %d, replayed %d, "
            "unknown message %d, bad data %d%s",
            r.unsigned,
            r.bad_signature,
            r.replayed,
            r.unknown_message,
            r.bad_data,
            "; link frames are being rejected: signing key mismatch?"
            if r.bad_signature or (r.unsigned and self.cfg.link.signing_key)
            else "",
            extra={"event": "link_rejects", **dataclasses.asdict(r)},
        ):
            self._rejects_logged = r.total

    def _speed_mps(self) -> float:
        assert self.link is not None
        motion = self.link.motion()
        return motion.ground_speed_mps if motion is not None else self.cfg.targets.fallback_speed_mps

    def _process(self, frame: Frame) -> None:
        assert self.link is not None and self.recorder is not None
        try:
            result = self.engine.infer(frame.image_rgb)
        except ModelOutputError as exc:
            self._bad_model_output(frame, exc)
            return
        if self.model_health.add(bad=False):
            LOG.warning(
                "model healthy again: %d good frames in a row; targets may flow",
                self.model_health.window,
                extra={"event": "model_healthy"},
            )
        t1 = time.perf_counter()
        plants = [
            decode_instance(inst.prob_box, offset_uv_px=inst.offset_uv_px, score=inst.score)
            for inst in result.instances
        ]
        t2 = time.perf_counter()
        centres_px = plant_centres_px(
            [p.centre_px for p in plants], [i.box_xyxy_px for i in result.instances]
        )
        ground = self.camera.pixel_to_ground(centres_px)
        image_wh = (frame.image_rgb.shape[1], frame.image_rgb.shape[0])
        self.odometer.advance(time.monotonic_ns(), self._speed_mps())
        s_capture = self.odometer.at(frame.t_mono_ns)
        grounded, sightings = grounded_sightings(
            ground_cart_m=ground,
            centres_px=centres_px,
            confidences=[i.score for i in result.instances],
            boxes_xyxy_px=[i.box_xyxy_px for i in result.instances],
            image_wh=image_wh,
            radius_m=self.cfg.targets.spray_radius_m,
            frame_index=frame.index,
            t_capture_ns=frame.t_mono_ns,
        )
        updates = self.associator.update(sightings, s_capture)
        # Each detection's track (target) id, -1 for one not on the ground: its colour in Rerun.
        track_ids = np.full(len(result.instances), -1, np.int64)
        for u in updates:
            if u.sighting >= 0:
                track_ids[grounded[u.sighting]] = u.track.target_id
        self._log_field_map_once(frame.t_mono_ns, s_capture)
        sent_ids, targets_xy = self._send(frame, updates, s_capture)
        t3 = time.perf_counter()
        latency_ms = (time.monotonic_ns() - frame.t_mono_ns) / 1e6
        self.stats.frames += 1
        self.stats.last_frame_index = frame.index
        if self.stats.first_capture_ns is None:
            self.stats.first_capture_ns = frame.t_mono_ns
        self.stats.last_capture_ns = frame.t_mono_ns
        self.stats.detections += len(result.instances)
        self.stats.plants = self.associator.plants_seen
        self.stats.latency_ms.append(latency_ms)
        timings = {
            **result.timings_ms,
            "decode": (t2 - t1) * 1e3,
            "targets": (t3 - t2) * 1e3,
            "capture_to_targets": latency_ms,
        }
        for k, v in timings.items():
            self.stats.stage_ms.setdefault(k, deque(maxlen=STATS_WINDOW)).append(v)
        self.recorder.log_frame(
            frame_index=frame.index,
            capture_wall_ns=frame.t_wall_ns,
            image_rgb=frame.image_rgb,
            boxes_xyxy_px=np.array([i.box_xyxy_px for i in result.instances], np.float32).reshape(-1, 4),
            scores=np.array([i.score for i in result.instances], np.float32),
            masks=[(i.prob_box, i.offset_uv_px) for i in result.instances],
            skeletons_px=[p.segments_px for p in plants],
            centres_px=centres_px,
            targets_cart_m=np.array(targets_xy, np.float64).reshape(-1, 2),
            target_ids=sent_ids,
            target_radius_m=self.cfg.targets.spray_radius_m,
            latency_ms=timings,
            fps=self.stats.processing_fps(),
            drops={
                **(dict(self.grabber.stats.dropped) if self.grabber else {}),
                "replaced": self.grabber.stats.replaced if self.grabber else 0,
                **{f"model_{k}": v for k, v in self.stats.model_output_dropped.items()},
                **{f"link_rejected_{k}": v for k, v in dataclasses.asdict(self.link.rejects()).items()},
            },
            link_state="healthy" if self.link.healthy else "; ".join(self.link.health().reasons),
            track_ids=track_ids,
            cart_odom_m=s_capture,
        )

    def _log_field_map_once(self, t_capture_ns: int, s_capture_m: float) -> None:
        """With the simulator's one shared cart: the field's true plants on the Rerun map, whose
        x is the odometry (m travelled), so ``field x - map x`` is fixed at the first frame."""
        if self._field_to_map_m is not None or self.field is None or self.cart_motion is None:
            return
        assert self.recorder is not None
        self._field_to_map_m = self.cart_motion.position_m(t_capture_ns) - s_capture_m
        off = self._field_to_map_m
        self.recorder.log_field_map(
            plants_xy_m=[(p.center_m[0] - off, p.center_m[1]) for p in self.field.plants],
            x_range_m=(-off, self.field.length_m - off),
            y_range_m=(-self.field.width_m / 2, self.field.width_m / 2),
        )

    def _bad_model_output(self, frame: Frame, exc: ModelOutputError) -> None:
        """Drop a frame whose model output broke the contract: counted, logged (rate-limited),
        and a model that keeps doing it is declared unhealthy (no heartbeat, no targets)."""
        assert self.link is not None
        self.stats.model_output_dropped[exc.reason] += 1
        self._rate_log.log(
            logging.WARNING,
            f"model_output:{exc.reason}",
            "frame %d dropped: %s",
            frame.index,
            exc,
            extra={"event": "model_output_dropped", "reason": exc.reason},
        )
        if self.model_health.add(bad=True):
            self.link.set_pipeline_healthy(False)
            LOG.error(
                "model declared unhealthy: %d of its last %d frames had unusable output (%s); "
                "no targets until %d good frames in a row. Check the model file (`nutsedge doctor`)",
                self.model_health.bad_in_window,
                len(self.model_health.recent_bad),
                ", ".join(f"{k} {v}" for k, v in sorted(self.stats.model_output_dropped.items())),
                self.model_health.window,
                extra={"event": "model_unhealthy"},
            )

    def _send(
        self, frame: Frame, updates: list[Update], s_capture: float
    ) -> tuple[list[int], list[tuple[float, float]]]:
        """Filter, send and journal the targets of one frame; returns the ids and cart xy sent.

        Write-ahead with group commit: every target the frame will try is journalled as an
        ``intent`` in one durable write before any goes on the wire, then the outcomes
        (``sent`` with the autopilot's capture time, or ``dropped`` with the reason) in a second
        one, before anything reports them. A SIGKILL in between leaves intents without outcome,
        which ``edge.journal.read_journal`` lists; nothing reported as sent is ever lost.
        """
        assert self.link is not None and self.journal is not None
        cfg = self.cfg.targets
        outcomes: list[JournalEntry] = []
        to_send: list[tuple[Update, SprayTarget, JournalEntry]] = []
        for u in updates:
            if not u.send:
                continue
            t = u.track
            x, y = t.cart_xy_m(s_capture)  # where the plant was, in the cart frame, at capture time
            entry = JournalEntry(
                event="intent",
                target_id=t.target_id,
                x_cart_m=round(x, 4),
                y_cart_m=round(y, 4),
                radius_m=t.radius_m,
                confidence=round(t.confidence, 4),
                frame_index=frame.index,
                extra={"update": t.sent_xy_odom_m is not None},
            )
            age_ms = (time.monotonic_ns() - frame.t_mono_ns) / 1e6
            reason = drop_reason(
                x_cart_m=x,
                y_cart_m=y,
                confidence=t.confidence,
                age_ms=age_ms,
                model_healthy=self.model_health.healthy,
                min_confidence=cfg.min_confidence,
                reach_y_m=cfg.reach_y_m,
                min_x_m=cfg.min_x_m,
                latency_budget_ms=cfg.latency_budget_ms,
            )
            if reason:
                outcomes.append(self._dropped(entry, reason))
                continue
            target = SprayTarget(
                target_id=t.target_id,
                x_cart_m=x,
                y_cart_m=y,
                radius_m=t.radius_m,
                confidence=t.confidence,
                captured_local_ns=frame.t_mono_ns,
                flags=TARGET_FLAG_NEW
                if t.sent_xy_odom_m is None
                else TARGET_FLAG_UPDATE,  # NEW until one went out
            )
            to_send.append((u, target, entry))
        self.journal.record([e for _, _, e in to_send])
        sent_ids: list[int] = []
        sent_xy: list[tuple[float, float]] = []
        for u, target, entry in to_send:
            if self.relay is not None:
                plan = self.relay.submit(target)
                result = SendResult(sent=plan.scheduled, reason=plan.reason)
            else:
                result = self.link.send_target(target)
            if result.sent:
                outcomes.append(
                    dataclasses.replace(entry, event="sent", capture_time_usec=result.time_capture_usec)
                )
                u.track.mark_sent()
                sent_ids.append(target.target_id)
                sent_xy.append((target.x_cart_m, target.y_cart_m))
            else:
                outcomes.append(self._dropped(entry, f"link: {result.reason}"))
        self.journal.record(outcomes)
        self.stats.sent += len(sent_ids)
        return sent_ids, sent_xy

    def _dropped(self, entry: JournalEntry, reason: str) -> JournalEntry:
        self.stats.dropped[reason.split(" (")[0].split(":")[0]] += 1
        return dataclasses.replace(entry, event="dropped", reason=reason)

    # -- shutdown ----------------------------------------------------------------------------

    def close(self) -> dict[str, Any]:
        """Stop spraying first (link closed: no heartbeat, no targets), then flush everything."""
        self.notifier.stopping()
        if self.relay is not None:
            self.relay.close()  # closes any open valve while the link is still up
        link_rejects = None
        if self.link is not None:
            self.link.set_pipeline_healthy(False)
            link_rejects = dataclasses.asdict(self.link.rejects())
            self.link.close()
        if self.grabber is not None:
            self.grabber.close()
        spray_score = self._spray_score()
        if self.sim is not None:
            self.sim.close()
        summary = self.stats.summary()
        summary["stop_reason"] = self.stop_reason
        summary["model_healthy"] = self.model_health.healthy
        summary["exit_code"] = self.exit_code
        if link_rejects is not None:
            summary["link_rejects"] = link_rejects
        if spray_score is not None:
            summary["spray_score"] = spray_score
        summary["run_dir"] = str(self.run_dir)
        self.notifier.close()
        if self.journal is not None:
            try:
                self.journal.close()
            except JournalError as exc:
                LOG.error("%s", exc, extra={"event": "journal_failed"})
                self.exit_code = EXIT_JOURNAL_FAILED
                summary["exit_code"] = self.exit_code
            summary["journal"] = str(self.journal.path)
        if self._log_handler is not None:
            logging.getLogger().removeHandler(self._log_handler)
            self._log_handler = None
        if self.recorder is not None:
            self.recorder.close()
            summary["recording"] = [str(p) for p in self.recorder.paths]
            paused = self.recorder.status().paused_reason
            if paused is not None:
                summary["recording_paused"] = paused
        if self.grabber is not None:
            summary["camera_drops"] = {
                **dict(self.grabber.stats.dropped),
                "replaced": self.grabber.stats.replaced,
            }
        try:
            write_json_atomic(self.run_dir / "summary.json", summary)
        except OSError as exc:
            LOG.error(
                "summary.json not written (%s); the summary is in this log line",
                exc,
                extra={"event": "summary_not_written", "summary": summary},
            )
        LOG.info(
            "stopped",
            extra={"event": "stopped", **{k: v for k, v in summary.items() if k != "targets_dropped"}},
        )
        return summary

    def _spray_score(self) -> dict[str, Any] | None:
        """With the simulated camera and sprayer: what was sprayed against the field's truth
        (``score.json`` and the strip picture ``score.png`` in the run folder)."""
        if not isinstance(self.sim, ScoringSprayer) or self.field is None or self.cart_motion is None:
            return None
        first, last = self.stats.first_capture_ns, self.stats.last_capture_ns
        if first is None or last is None:
            return None
        from edge.sim.score import seen_region, write_score
        from edge.sim.sprayer import score_sprayer

        region = seen_region(
            cart_x_first_m=self.cart_motion.position_m(first),
            cart_x_last_m=self.cart_motion.position_m(last),
            footprint_cart_m=self.camera.footprint_cart_m(),
            bar_y_range_m=self.sim.bar.y_range_m,
            field_length_m=self.field.length_m,
            margin_m=0.05,
        )
        score, sprays = score_sprayer(self.sim, field_map=self.field, region=region)
        if self.recorder is not None and self._field_to_map_m is not None and sprays:
            off = self._field_to_map_m
            self.recorder.log_sprays([(sp.x0_m - off, sp.x1_m - off, sp.y0_m, sp.y1_m) for sp in sprays])
        write_score(
            self.run_dir, score=score, sprays=sprays, targets=self.sim.targets(), field_map=self.field
        )
        return score.headline()

    def run(self) -> dict[str, Any]:
        try:
            self.start()
            while self.step():
                pass
        finally:
            summary = self.close()
        return summary


def new_run_dir(runs_dir: str | Path) -> Path:
    stamp = time.strftime("%Y%m%d-%H%M%S")
    base = Path(runs_dir) / f"run-{stamp}"
    path, k = base, 1
    while path.exists():
        path = base.with_name(f"{base.name}-{k}")
        k += 1
    return path
