"""The on-cart loop (DESIGN.md "The edge loop"): frames in, spray targets out.

capture -> preprocess -> onnxruntime -> paste masks -> decode skeletons -> plant centre ->
pixel to ground (calib) -> associate with earlier sightings -> MAVLink -> journal and Rerun.

Fail closed: no target leaves before the camera, the model and the link are healthy; a frame
older than its latency budget sends nothing; losing the autopilot's heartbeat stops spraying
(the link refuses); SIGTERM / SIGINT stop spraying, flush the journal and the recording, and
exit 0. ``Daemon`` is a loop with ``start / step / close`` (``run`` drives it).

Over 400 lines because the loop's fail-closed reactions (camera lost, model unhealthy, journal
failed, link frames rejected) stay beside the loop they guard, each a short method; building and
closing the parts (edge.parts), the target rules (edge.targets), sending (edge.send), counting
(edge.run_stats) and the simulator (edge.sim.rig) live elsewhere.
"""

from __future__ import annotations

import dataclasses
import itertools
import logging
import math
import signal
import threading
import time
from collections.abc import Callable
from functools import partial
from pathlib import Path
from types import FrameType
from typing import Any

import numpy as np
import numpy.typing as npt

from edge.capture import Frame
from edge.config import Config
from edge.inference import InferenceEngine, InferenceResult, ModelHealth, ModelOutputError
from edge.journal import JournalError
from edge.logs import RateLimitedLog
from edge.parts import (
    EXIT_JOURNAL_FAILED,
    EXIT_UNAVAILABLE,
    LINK_HEALTHY_WAIT_S,
    Parts,
    StartupError,
    wait_until_healthy,
)
from edge.recording import Detections, LoopStatus, RecorderLogHandler, TargetMarks
from edge.rig import Rig
from edge.run_dir import write_json_atomic
from edge.run_stats import RunStats
from edge.sdnotify import Notifier
from edge.send import TargetSender
from edge.skeleton import DecodedPlant, decode_instance
from edge.targets import (
    Associator,
    Odometer,
    claimed_peaks_px,
    grounded_sightings,
    needs_decoder,
    plant_centres_px,
    send_by_x_m,
    spray_point_px,
    view_near_x_m,
)

LOG = logging.getLogger("nutsedge.daemon")
RECENT_FRAMES = 8
"""Frames whose longest capture-to-target latency and interval place ``send_by_x_m``."""


class Daemon:
    """``Daemon(config=cfg, run_dir=Path(...)).run()`` -> summary dict.

    The loop reads capture -> infer -> decode -> ground -> targets -> send -> record; its parts
    (``self.parts``, edge.parts) are opened by ``start`` from the config."""

    def __init__(
        self,
        *,
        config: Config,
        run_dir: Path,
        realtime: bool | None = None,
        engine: InferenceEngine | None = None,
        rig: Rig | None = None,
    ):
        """``engine`` replaces the configured model (benchmarks drive the same loop with others);
        ``rig`` the simulator rig the config names (``edge.parts.build_rig``), e.g. one on a
        given cart speed profile (``edge.sim.rig.SimRig(motion=...)``)."""
        self.cfg = config
        self.run_dir = run_dir
        self.realtime = config.sim.realtime if realtime is None else realtime
        self.stats = RunStats()
        self.parts = Parts()
        self._engine_override = engine
        self._rig_override = rig
        self._stop = threading.Event()
        self.stop_reason = ""
        self.sender: TargetSender | None = None
        self._log_handler: RecorderLogHandler | None = None
        self.odometer = Odometer()
        self.notifier = Notifier()
        self._camera_reported_ok = True  # READY=1 says "processing frames"
        self.associator = Associator.from_config(config.targets)
        self.model_health = ModelHealth()
        self._rate_log = RateLimitedLog(LOG, interval_s=10.0)
        self.exit_code = 0
        """0, or EXIT_JOURNAL_FAILED when the journal failed (``nutsedge run`` exits with it)."""
        self._first_frame: Frame | None = None
        self._rejects_logged = 0
        self._cut_margin_px = 0.0
        """targets.cut_margin_m in frame px at the camera's sampling (set once the camera is open)."""
        self._view_near_x_m = -math.inf
        """The near edge of the camera's view on the ground, cart x (m; set once the camera is open)."""

    # -- lifecycle ---------------------------------------------------------------------------

    def start(self) -> None:
        """Open every part (edge.parts.Parts.open) and wait for the first frame; raises
        StartupError (nothing sprayed) when a part is not usable."""
        cfg, p = self.cfg, self.parts
        p.open(
            cfg, self.run_dir, realtime=self.realtime, engine=self._engine_override, rig=self._rig_override
        )
        assert p.journal and p.link and p.recorder and p.grabber and p.camera
        self.sender = TargetSender(journal=p.journal, link=p.link, relay=p.relay, rules=cfg.targets)
        self._cut_margin_px = cfg.targets.cut_margin_m / p.camera.m_per_px_at_centre()
        self._view_near_x_m = view_near_x_m(p.camera.footprint_cart_m())
        # The Python log lines (this loop, the link, the camera) go to the recording's log view too.
        self._log_handler = RecorderLogHandler(p.recorder)
        logging.getLogger().addHandler(self._log_handler)
        if not wait_until_healthy(p.link, LINK_HEALTHY_WAIT_S, stop=self._stop):
            LOG.warning("link not healthy yet: %s; targets wait", "; ".join(p.link.health().reasons))
        if p.rig is not None:
            p.rig.start()  # the simulated cart starts to move as the camera starts
        p.grabber.start()
        self._first_frame = p.grabber.latest(timeout_s=cfg.camera.first_frame_timeout_s)
        if self._first_frame is None:
            st = p.grabber.stats
            drops = ", ".join(f"{k} {v}" for k, v in sorted(st.dropped.items())) or "none"
            w, h = p.camera.image_size_wh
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
                "model": str(p.model),
                "source": cfg.camera.source,
                "link": p.link_url,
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
        assert self.parts.grabber is not None and self.parts.link is not None
        if self._stop.is_set():
            return False
        frame, self._first_frame = self._first_frame or self._next_frame(), None
        camera_ok = self.parts.grabber.healthy(max_age_s=max(2.0, 3.0 / self.cfg.camera.fps))
        # A camera or a model that is not healthy stops the heartbeat and every target (the link
        # refuses them).
        self.parts.link.set_pipeline_healthy(camera_ok and self.model_health.healthy)
        self._report_camera(camera_ok)
        if frame is None:
            if self.parts.grabber.ended:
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

    def _next_frame(self) -> Frame | None:
        """The newest frame, or the next one when the newest has waited longer than
        ``camera.fresh_frame_periods`` of the camera's period (edge.capture.FrameGrabber.latest)."""
        assert self.parts.grabber is not None
        share = self.cfg.camera.fresh_frame_periods
        return self.parts.grabber.latest(timeout_s=1.0, fresh_periods=share if share < 1 else None)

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
        assert self.parts.link is not None
        self.parts.link.set_pipeline_healthy(False)
        if self.parts.relay is not None:
            self.parts.relay.close()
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
        assert self.parts.link is not None
        r = self.parts.link.rejects()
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
        assert self.parts.link is not None
        motion = self.parts.link.motion()
        return motion.ground_speed_mps if motion is not None else self.cfg.targets.fallback_speed_mps

    def _send_by_x_m(self, frame: Frame, speed_mps: float) -> float:
        """Where a held plant must be sent from (edge/targets.py ``send_by_x_m``) at the cart's
        speed now, with the longest capture-to-target latency (capped at the latency budget: an
        older frame sends nothing anyway) plus the sprayer's own (targets.sprayer_latency_ms: its
        valve opens that long after the target leaves) and the longest interval between frames
        of the last few frames (a slow next frame must still be in time); -inf when
        targets.confirm_in_time is off."""
        t = self.cfg.targets
        if not t.confirm_in_time:
            return -math.inf
        recent = list(itertools.islice(reversed(self.stats.latency_ms), RECENT_FRAMES))
        latency_ms = max(recent) if recent else (time.monotonic_ns() - frame.t_mono_ns) / 1e6
        captures = sorted(
            [*itertools.islice(reversed(self.stats.capture_ns), RECENT_FRAMES), frame.t_mono_ns]
        )
        intervals_ns = [b - a for a, b in itertools.pairwise(captures)]
        return send_by_x_m(
            view_near_x_m=self._view_near_x_m,
            spray_radius_m=t.spray_radius_m,
            speed_mps=speed_mps,
            latency_s=(min(latency_ms, t.latency_budget_ms) + t.sprayer_latency_ms) / 1e3,
            frame_interval_s=max(intervals_ns, default=0) / 1e9,
        )

    def _process(self, frame: Frame) -> None:
        """capture -> infer -> decode -> ground -> targets -> send -> record, for one frame."""
        p = self.parts
        assert p.engine and p.camera and p.link and p.recorder and self.sender
        frame_age_ms = (time.monotonic_ns() - frame.t_mono_ns) / 1e6  # capture -> the loop's turn
        try:
            result = p.engine.infer(frame.image_rgb)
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
        source = self.cfg.model.centre_source
        head_px = [inst.centre_px for inst in result.instances]
        boxes = [i.box_xyxy_px for i in result.instances]
        peaks_px = claimed_peaks_px(boxes, result.peaks_uv_px) if source == "peak" else [None] * len(boxes)
        # Where the centre head or the map's peaks (peak_weight 1, or blended with the head) give
        # every spray point, none needs a skeleton: the loop does not decode (the recorder's
        # thread decodes what it draws, below).
        weight, blend = self.cfg.model.peak_weight, self.cfg.model.peak_blend
        no_decoder = not any(
            needs_decoder(h, peak, source, weight, blend) for h, peak in zip(head_px, peaks_px, strict=True)
        )
        plants = None if no_decoder else self._decode(result)
        t2 = time.perf_counter()
        decoded_px = [None] * len(head_px) if plants is None else [plant.centre_px for plant in plants]
        centres_px = plant_centres_px(
            [
                spray_point_px(h, d, source, peak, weight, blend)
                for h, d, peak in zip(head_px, decoded_px, peaks_px, strict=True)
            ],
            boxes,
        )
        speed_mps = self._speed_mps()
        self.odometer.advance(time.monotonic_ns(), speed_mps)
        s_capture = self.odometer.at(frame.t_mono_ns)
        grounded, sightings = grounded_sightings(
            ground_cart_m=p.camera.pixel_to_ground(centres_px),
            centres_px=centres_px,
            confidences=[i.score for i in result.instances],
            boxes_xyxy_px=boxes,
            image_wh=(frame.image_rgb.shape[1], frame.image_rgb.shape[0]),
            radius_m=self.cfg.targets.spray_radius_m,
            frame_index=frame.index,
            t_capture_ns=frame.t_mono_ns,
            cut_margin_px=self._cut_margin_px,
        )
        updates = self.associator.update(
            sightings, s_capture, send_by_x_m=self._send_by_x_m(frame, speed_mps)
        )
        # Each detection's track (target) id, -1 for one not on the ground: its colour in Rerun.
        track_ids = np.full(len(result.instances), -1, np.int64)
        for u in updates:
            if u.sighting >= 0:
                track_ids[grounded[u.sighting]] = u.track.target_id
        for i, target_id in self.associator.pieces.items():  # a piece of a plant: the plant's colour
            track_ids[grounded[i]] = target_id
        if p.rig is not None:
            p.rig.on_frame(p.recorder, t_capture_ns=frame.t_mono_ns, s_capture_m=s_capture)
        sent = self.sender.send(
            updates,
            frame_index=frame.index,
            t_capture_ns=frame.t_mono_ns,
            s_capture_m=s_capture,
            model_healthy=self.model_health.healthy,
        )
        self.stats.sent += len(sent.ids)
        self.stats.dropped.update(sent.dropped)
        t3 = time.perf_counter()
        latency_ms = (time.monotonic_ns() - frame.t_mono_ns) / 1e6
        timings = {
            "frame_age": frame_age_ms,
            **result.timings_ms,
            **({} if plants is None else {"decode": (t2 - t1) * 1e3}),
            "targets": (t3 - t2) * 1e3,
            "capture_to_targets": latency_ms,
        }
        # Skeletons no spray point needed are decoded on the recorder's thread, when it draws the
        # frame: the loop goes on to the next frame (and a frame the recorder drops is never decoded).
        skeletons_px: list[npt.NDArray[np.float32]] | Callable[[], list[npt.NDArray[np.float32]]] = (
            partial(self._skeletons_px, result) if plants is None else [plant.segments_px for plant in plants]
        )
        self.stats.count_frame(
            frame_index=frame.index,
            t_capture_ns=frame.t_mono_ns,
            detections=len(result.instances),
            plants=self.associator.plants_seen,
            timings_ms=timings,
        )
        p.recorder.log_frame(
            frame_index=frame.index,
            capture_wall_ns=frame.t_wall_ns,
            image_rgb=frame.image_rgb,
            detections=Detections(
                boxes_xyxy_px=np.array(boxes, np.float32).reshape(-1, 4),
                scores=np.array([i.score for i in result.instances], np.float32),
                masks=[(i.prob_box, i.offset_uv_px) for i in result.instances],
                skeletons_px=skeletons_px,
                centres_px=centres_px,
                track_ids=track_ids,
                peaks_px=result.peaks_uv_px,
            ),
            targets=TargetMarks(
                targets_cart_m=np.array(sent.xy_cart_m, np.float64).reshape(-1, 2),
                target_ids=sent.ids,
                target_radius_m=self.cfg.targets.spray_radius_m,
            ),
            status=LoopStatus(
                latency_ms=timings,
                fps=self.stats.processing_fps(),
                drops=self._drop_counts(),
                link_state="healthy" if p.link.healthy else "; ".join(p.link.health().reasons),
            ),
            cart_odom_m=s_capture,
        )

    @classmethod
    def _skeletons_px(cls, result: InferenceResult) -> list[npt.NDArray[np.float32]]:
        """Each detection's decoded leaf segments [K, 4] frame px (for the recording)."""
        return [plant.segments_px for plant in cls._decode(result)]

    @staticmethod
    def _decode(result: InferenceResult) -> list[DecodedPlant]:
        """Each detection's skeleton and the decoder's centre (the paper's III-B.4)."""
        return [
            decode_instance(inst.prob_box, offset_uv_px=inst.offset_uv_px, score=inst.score)
            for inst in result.instances
        ]

    def _drop_counts(self) -> dict[str, int]:
        """Everything dropped so far, for the recording: camera frames, model outputs, link frames."""
        p = self.parts
        assert p.grabber is not None and p.link is not None
        return {
            **dict(p.grabber.stats.dropped),
            "replaced": p.grabber.stats.replaced,
            **{f"model_{k}": v for k, v in self.stats.model_output_dropped.items()},
            **{f"link_rejected_{k}": v for k, v in dataclasses.asdict(p.link.rejects()).items()},
        }

    def _bad_model_output(self, frame: Frame, exc: ModelOutputError) -> None:
        """Drop a frame whose model output broke the contract: counted, logged (rate-limited),
        and a model that keeps doing it is declared unhealthy (no heartbeat, no targets)."""
        assert self.parts.link is not None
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
            self.parts.link.set_pipeline_healthy(False)
            LOG.error(
                "model declared unhealthy: %d of its last %d frames had unusable output (%s); "
                "no targets until %d good frames in a row. Check the model file (`nutsedge doctor`)",
                self.model_health.bad_in_window,
                len(self.model_health.recent_bad),
                ", ".join(f"{k} {v}" for k, v in sorted(self.stats.model_output_dropped.items())),
                self.model_health.window,
                extra={"event": "model_unhealthy"},
            )

    # -- shutdown ----------------------------------------------------------------------------

    def close(self) -> dict[str, Any]:
        """Stop spraying first (link closed: no heartbeat, no targets), then flush everything;
        the run's summary (also ``summary.json``)."""
        p = self.parts
        self.notifier.stopping()
        stopped = p.stop_spraying()
        scored = p.finish_rig(
            first_capture_ns=self.stats.first_capture_ns,
            last_capture_ns=self.stats.last_capture_ns,
            run_dir=self.run_dir,
        )
        self.notifier.close()
        journal_error = p.close_journal()
        if journal_error is not None:
            LOG.error("%s", journal_error, extra={"event": "journal_failed"})
            self.exit_code = EXIT_JOURNAL_FAILED
        if self._log_handler is not None:
            logging.getLogger().removeHandler(self._log_handler)
            self._log_handler = None
        summary = {
            **self.stats.summary(),
            "stop_reason": self.stop_reason,
            "model_healthy": self.model_health.healthy,
            "exit_code": self.exit_code,
            **stopped,
            **scored,
            "run_dir": str(self.run_dir),
            **p.close_files(),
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

    def run(self) -> dict[str, Any]:
        try:
            self.start()
            while self.step():
                pass
        finally:
            summary = self.close()
        return summary
