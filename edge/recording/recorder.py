"""The ``Recorder``: the loop's side of the Rerun recording. Every call returns at once; packets go
on bounded queues that one worker thread (``edge.recording.writer.Writer``) drains into the SDK
(the module docstring of ``edge.recording`` says why). ``RecorderLogHandler`` forwards log
records to it."""

from __future__ import annotations

import contextlib
import logging
import queue
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from edge.recording.packets import (
    STOP,
    Counters,
    Detections,
    FieldMapPacket,
    FlushPacket,
    FramePacket,
    LoopStatus,
    RecordedCamera,
    RecorderStatus,
    SpraysPacket,
    TargetMarks,
    TextPacket,
)
from edge.recording.spec import RerunSpec, parse_rerun_spec
from edge.recording.writer import Writer

if TYPE_CHECKING:
    import rerun.blueprint as rrb

    from calib.model import CameraModel

LOGGER_NAME = "edge.recording"
"""The logger of every module of the recorder (its own warnings are not forwarded to itself)."""
LOG = logging.getLogger(LOGGER_NAME)


class Recorder:
    """Log the edge loop to Rerun from a worker thread; the caller never blocks (see the module doc).

    ``log_frame`` / ``log_text`` / ``log_camera`` return at once (``False`` when the packet was
    dropped). Arrays are not copied: do not write into them after handing them over.
    ``flush`` and ``close`` wait at most their timeout. With ``spec`` "off" nothing starts and
    every call returns at once.

    jpeg_quality: JPEG quality of camera/image; None logs raw RGB (≈ 8× larger).
    image_scale: the image (and every camera/ overlay) is logged at this scale of the frame.
    image_every_n: log the image on every n-th frame only (overlays and metrics on every frame).
    rotate_mb: file sinks start a new file when the current one passes this size; files are
        then named ``<stem>-000.rrd``, ``-001`` ...; None writes one file.
    max_files: keep at most this many rotated files of this recorder (oldest deleted); None keeps all.
    min_free_mb, max_total_mb: the storage budget of file sinks (the recording yields to the
        target journal, which shares the disk). Checked before the first file, before each
        rotation and periodically: over ``max_total_mb`` (this recorder's files
        together) the oldest rotated files are deleted; when that is not enough, or the file
        system has less than ``min_free_mb`` free, the recording pauses (the file is closed,
        frames are dropped and counted as "storage_budget", the reason is logged and kept in
        ``status().paused_reason``) and, when rotating, resumes in a new file once there is room
        again (``RESUME_MARGIN`` above the floor). Free space is checked before every frame,
        the total before each rotation and every ``probe_interval_s``. None: no such limit.
    Rotated files are numbered after any of the same name already in the folder (a continued
    run never overwrites an earlier recording).
    queue_frames: frames waiting for the worker before new ones are dropped.
    """

    def __init__(
        self,
        *,
        spec: RerunSpec | str,
        application_id: str = "nutsedge",
        run_dir: str | Path = "runs",
        recording_name: str | None = None,
        jpeg_quality: int | None = 75,
        image_scale: float = 0.5,
        image_every_n: int = 1,
        rotate_mb: float | None = 64.0,
        max_files: int | None = None,
        queue_frames: int = 4,
        class_names: Sequence[str] = ("nutsedge",),
        camera: RecordedCamera | None = None,
        serve_memory_limit: str = "256MiB",
        probe_interval_s: float = 2.0,
        blueprint: rrb.Blueprint | None = None,
        min_free_mb: float | None = None,
        max_total_mb: float | None = None,
    ) -> None:
        self.spec = parse_rerun_spec(spec) if isinstance(spec, str) else spec
        if jpeg_quality is not None and not 1 <= jpeg_quality <= 100:
            raise ValueError(f"jpeg_quality: must be in 1..100 or None (raw), got {jpeg_quality}")
        if not 0 < image_scale <= 1:
            raise ValueError(f"image_scale: must be in (0, 1], got {image_scale}")
        if image_every_n < 1:
            raise ValueError(f"image_every_n: must be >= 1, got {image_every_n}")
        if rotate_mb is not None and not rotate_mb > 0:
            raise ValueError(f"rotate_mb: must be > 0 or None, got {rotate_mb}")
        if max_files is not None and max_files < 1:
            raise ValueError(f"max_files: must be >= 1 or None, got {max_files}")
        if queue_frames < 1:
            raise ValueError(f"queue_frames: must be >= 1, got {queue_frames}")
        for name, limit in (("min_free_mb", min_free_mb), ("max_total_mb", max_total_mb)):
            if limit is not None and not limit > 0:
                raise ValueError(f"{name}: must be > 0 or None, got {limit}")
        self.min_free_bytes = None if min_free_mb is None else int(min_free_mb * 1e6)
        self.max_total_bytes = None if max_total_mb is None else int(max_total_mb * 1e6)
        self.application_id = application_id
        self.run_dir = Path(run_dir)
        self.jpeg_quality = jpeg_quality
        self.image_scale = float(image_scale)
        self.image_every_n = int(image_every_n)
        self.rotate_bytes = None if rotate_mb is None else int(rotate_mb * 1e6)
        self.max_files = max_files
        self.class_names = tuple(class_names)
        self.serve_memory_limit = serve_memory_limit
        self.probe_interval_s = float(probe_interval_s)
        self.recording_name = recording_name or time.strftime("nutsedge-%Y%m%d-%H%M%S")
        self.blueprint = blueprint
        # Shared with the worker (edge.recording.writer), under ``lock``:
        self.lock = threading.Lock()
        self.counts = Counters()
        self.files: list[Path] = []
        self.frame_queue: queue.Queue[object] = queue.Queue(maxsize=queue_frames)
        # Text and camera packets go to their own small queue so a frame backlog never drops them first.
        self.side_queue: queue.Queue[object] = queue.Queue(maxsize=256)
        self.stop_event = threading.Event()
        self._closed = False
        self._thread: threading.Thread | None = None
        if self.spec.mode != "off":
            writer = Writer(self, camera=camera)
            self._thread = threading.Thread(target=writer.run, name="rerun-recorder", daemon=True)
            self._thread.start()

    # --- the caller's side: never blocks -----------------------------------------------------

    @property
    def enabled(self) -> bool:
        return self.spec.mode != "off"

    def log_frame(
        self,
        *,
        frame_index: int,
        capture_wall_ns: int,
        image_rgb: npt.NDArray[np.uint8] | None = None,
        detections: Detections | None = None,
        targets: TargetMarks | None = None,
        status: LoopStatus | None = None,
        cart_odom_m: float | None = None,
    ) -> bool:
        """Queue one frame's record; True if queued, False if dropped (off, closed, queue full).

        image_rgb: uint8 [H, W, 3] RGB (or [H, W] grey) frame.
        detections: what the model saw, in frame pixels (``Detections``).
        targets: the targets sent, in the cart frame (``TargetMarks``).
        status: latency per stage, fps, drops, the link's state (``LoopStatus``).
        cart_odom_m: the cart's odometry (m travelled) at capture: its pose on the ``field`` map, where
        the targets are drawn too.
        None leaves that part out of this frame.
        """
        if self._thread is None:
            return False
        if self._closed:
            self.count_drop("closed")
            return False
        packet = FramePacket(
            frame_index=int(frame_index),
            capture_wall_ns=int(capture_wall_ns),
            image_rgb=image_rgb,
            detections=detections,
            targets=targets,
            status=status,
            cart_odom_m=cart_odom_m,
        )
        try:
            self.frame_queue.put_nowait(packet)
        except queue.Full:
            self.count_drop("queue_full")
            return False
        with self.lock:
            self.counts.queued += 1
        return True

    def log_text(self, level: str, message: str) -> bool:
        """Queue a line for the ``log`` entity (TextLog); False if dropped."""
        return self._put_side(TextPacket(level=level.upper(), message=message, wall_ns=time.time_ns()))

    def log_field_map(
        self,
        *,
        plants_xy_m: npt.ArrayLike,
        x_range_m: tuple[float, float],
        y_range_m: tuple[float, float],
    ) -> bool:
        """The strip's true plants [P, 2] (x, y) m and its extent, in the map (odometry) frame:
        drawn static under ``field/`` (and again in every new file)."""
        return self._put_side(
            FieldMapPacket(
                plants_xy_m=np.asarray(plants_xy_m, np.float64).reshape(-1, 2),
                x_range_m=(float(x_range_m[0]), float(x_range_m[1])),
                y_range_m=(float(y_range_m[0]), float(y_range_m[1])),
            )
        )

    def log_sprays(self, rects_m: npt.ArrayLike) -> bool:
        """What was sprayed: rectangles [S, 4] (x0, x1, y0, y1) m in the map frame (``field/sprays``)."""
        return self._put_side(SpraysPacket(rects_m=np.asarray(rects_m, np.float64).reshape(-1, 4)))

    def log_camera(self, camera: RecordedCamera | CameraModel) -> bool:
        """Set (or replace) the camera drawn in 3D (a ``calib`` CameraModel is converted with
        ``RecordedCamera.from_model``); it is logged static, and again in every new file."""
        if self._thread is None or self._closed:
            return False
        if not isinstance(camera, RecordedCamera):
            camera = RecordedCamera.from_model(camera)
        return self._put_side(camera)

    def flush(self, *, timeout_s: float = 2.0) -> bool:
        """Wait (at most ``timeout_s``) until everything queued reached the sink; True if it did."""
        if self._thread is None or not self._thread.is_alive():
            return self._thread is None
        if self._closed:
            return False
        done = threading.Event()
        deadline = time.monotonic() + timeout_s
        try:  # behind the frames already queued, so they are flushed too
            self.frame_queue.put(FlushPacket(done=done, timeout_s=timeout_s), timeout=timeout_s)
        except queue.Full:
            return False
        return done.wait(max(0.0, deadline - time.monotonic()))

    def close(self, *, timeout_s: float = 5.0) -> bool:
        """Log what is queued, finalise the file (its footer), stop the worker; True if it finished in time.

        A worker stuck in the SDK (a viewer that never answers) is left behind as a daemon
        thread, and Rerun's exit handler, which would wait for it, is unregistered, so the
        process still exits promptly.
        """
        if self._closed:
            return self._thread is None or not self._thread.is_alive()
        self._closed = True
        if self._thread is None:
            return True
        self.stop_event.set()
        with contextlib.suppress(queue.Full):
            self.frame_queue.put_nowait(STOP)
        self._thread.join(timeout_s)
        if self._thread.is_alive():
            import rerun as rr

            LOG.warning("rerun recorder did not stop within %.1f s; leaving it behind", timeout_s)
            rr.unregister_shutdown()
            return False
        return True

    def status(self) -> RecorderStatus:
        with self.lock:
            c = self.counts
            alive = self._thread is not None and self._thread.is_alive()
            return RecorderStatus(
                mode=self.spec.mode,
                healthy=self.spec.mode == "off" or (alive and c.last_ok and c.viewer_ok and c.sink_ok),
                frames_queued=c.queued,
                frames_logged=c.logged,
                frames_dropped=dict(c.dropped),
                errors=c.errors,
                last_error=c.last_error,
                files=tuple(self.files),
                paused_reason=c.paused_reason,
            )

    @property
    def paths(self) -> tuple[Path, ...]:
        """The .rrd files written so far (oldest first; pruned ones left out)."""
        with self.lock:
            return tuple(self.files)

    @property
    def healthy(self) -> bool:
        return self.status().healthy

    @property
    def errors(self) -> int:
        return self.status().errors

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _put_side(self, item: object) -> bool:
        if self._thread is None or self._closed:
            return False
        try:
            self.side_queue.put_nowait(item)
        except queue.Full:
            self.count_drop("side_queue_full")
            return False
        return True

    def count_drop(self, reason: str) -> None:
        with self.lock:
            self.counts.drop(reason)


class RecorderLogHandler(logging.Handler):
    """Forward log records to a ``Recorder``'s ``log`` entity (non-blocking, like every Recorder call)."""

    def __init__(self, recorder: Recorder, *, level: int = logging.INFO) -> None:
        super().__init__(level=level)
        self.recorder = recorder

    def emit(self, record: logging.LogRecord) -> None:
        if record.name.startswith(LOGGER_NAME):  # the recorder's own warnings would loop back
            return
        try:
            self.recorder.log_text(record.levelname, f"{record.name}: {record.getMessage()}")
        except Exception:  # logging.Handler's contract: a handler never raises into the caller
            self.handleError(record)
