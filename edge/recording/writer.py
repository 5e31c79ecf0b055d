"""The recorder's worker: the only thread that calls Rerun.

``Writer.run`` opens the sink (a file, a gRPC server or a viewer), then takes packets off the
recorder's queues until ``STOP``: frames go through the storage budget, the viewer probe and the
file rotation before the ``Drawer`` logs them; every SDK call goes through ``guard``, which counts
an error instead of raising it. What the worker keeps between packets (the file number, whether a
sink is open, whether the recording is paused, when to probe next) are the writer's own fields.
"""

from __future__ import annotations

import contextlib
import logging
import queue
import time
import uuid
from collections.abc import Callable
from functools import partial
from pathlib import Path
from typing import TYPE_CHECKING

from edge.recording.blueprint import BlueprintPerFile, default_blueprint
from edge.recording.draw import Drawer
from edge.recording.packets import (
    STOP,
    FieldMapPacket,
    FlushPacket,
    FramePacket,
    RecordedCamera,
    SpraysPacket,
    TextPacket,
)
from edge.recording.spec import url_host_port, viewer_reachable
from edge.recording.storage import storage_problem, total_bytes

if TYPE_CHECKING:
    import rerun as rr
    import rerun.blueprint as rrb

    from edge.recording.recorder import Recorder

LOG = logging.getLogger("edge.recording")


class Writer:
    """The worker of ``recorder`` (its settings, lock, counters, file list and queues)."""

    def __init__(self, recorder: Recorder, *, camera: RecordedCamera | None) -> None:
        self.r = recorder
        self.draw = Drawer(
            image_scale=recorder.image_scale,
            image_every_n=recorder.image_every_n,
            jpeg_quality=recorder.jpeg_quality,
            class_names=recorder.class_names,
            camera=camera,
            counts=self._dropped_and_errors,
        )
        self.file_index = 0
        """Number of the rotated file being written (``<stem>-NNN.rrd``)."""
        self.open = False
        """Whether a sink is open (a file, a server, a viewer connection)."""
        self.paused = False
        """Paused by the storage budget: frames are dropped until there is room again."""
        self.next_probe = 0.0
        self.next_sink_check = 0.0
        self.next_budget_check = 0.0
        """time.monotonic() of the next viewer probe, file-sink flush check, budget check."""
        self._rec: rr.RecordingStream | None = None
        self._blueprint: rrb.Blueprint | None = None
        self._blueprints: BlueprintPerFile | None = None
        self._probe_host, self._probe_port = url_host_port(recorder.spec.url)

    @property
    def rec(self) -> rr.RecordingStream:
        assert self._rec is not None, "the stream is made when run() starts"
        return self._rec

    # --- the thread ------------------------------------------------------------------------

    def run(self) -> None:
        import rerun as rr

        r = self.r
        self._rec = rr.RecordingStream(r.application_id, recording_id=uuid.uuid4())
        blueprint = r.blueprint if r.blueprint is not None else default_blueprint()
        self._blueprint = blueprint
        self._blueprints = BlueprintPerFile(r.application_id, blueprint)
        self.file_index = self.next_free_index()
        with r.lock:
            r.counts.viewer_ok = r.spec.mode != "connect"
        problem = self.over_budget()
        if problem is not None:
            self.next_budget_check = time.monotonic() + r.probe_interval_s
            self.pause(problem)
        elif r.spec.mode != "connect" and not self.guard("opening the sink", self.open_sink):
            LOG.warning("rerun sink %s could not be opened; recording nothing", r.spec)
        while (item := self.next_item()) is not STOP:
            self.handle(item)
        # Log what is still queued (bounded by the queue sizes), then finalise the file's footer.
        for q in (r.side_queue, r.frame_queue):
            while True:
                try:
                    self.handle(q.get_nowait())
                except queue.Empty:
                    break
        if self.open:
            self.guard("flushing", partial(self.rec.flush, timeout_sec=2.0))
            self.guard("closing the sink", self.rec.disconnect)
        with r.lock:
            r.counts.viewer_ok = False

    def next_item(self) -> object:
        r = self.r
        while True:
            try:
                return r.side_queue.get_nowait()
            except queue.Empty:
                pass
            try:
                return r.frame_queue.get(timeout=0.05)
            except queue.Empty:
                if r.stop_event.is_set() and r.side_queue.empty():
                    return STOP

    def handle(self, item: object) -> None:
        r, rec, draw = self.r, self.rec, self.draw
        if isinstance(item, FramePacket):
            self.check_budget()
            if self.paused:
                r.count_drop("storage_budget")
                return
            if not self.sink_ready():
                r.count_drop("viewer_unreachable" if r.spec.mode == "connect" else "sink_closed")
                return
            if self.guard("logging a frame", partial(draw.log_frame, rec, item)):
                with r.lock:
                    r.counts.logged += 1
            if r.spec.mode == "save" and time.monotonic() >= self.next_sink_check:
                self.next_sink_check = time.monotonic() + r.probe_interval_s
                self.check_file_sink()
            if r.spec.mode == "save" and r.rotate_bytes is not None:
                try:
                    size = self.file_path(self.file_index).stat().st_size
                except OSError:
                    size = 0
                if size >= r.rotate_bytes:
                    problem = self.over_budget()
                    if problem is not None:
                        self.pause(problem)
                    elif self.guard("rotating the file", self.rotate):
                        self.prune_files()
        elif isinstance(item, TextPacket):
            if self.sink_ready():
                self.guard("logging text", partial(draw.log_text, rec, item))
        elif isinstance(item, RecordedCamera):
            draw.camera = item
            if self.open:
                self.guard("logging the camera", partial(draw.log_static, rec))
        elif isinstance(item, FieldMapPacket):
            draw.field_map = item
            if self.open:
                self.guard("logging the field map", partial(draw.log_field_map, rec, item))
        elif isinstance(item, SpraysPacket):
            if self.sink_ready():
                self.guard("logging the sprays", partial(draw.log_sprays, rec, item))
        elif isinstance(item, FlushPacket):
            if self.open:
                self.guard("flushing", partial(rec.flush, timeout_sec=item.timeout_s))
            item.done.set()

    def guard(self, what: str, fn: Callable[[], object]) -> bool:
        r = self.r
        try:
            fn()
        except Exception as exc:  # the SDK's errors must never reach the loop; counted instead
            with r.lock:
                r.counts.errors += 1
                r.counts.last_error = f"{what}: {type(exc).__name__}: {exc}"
                r.counts.last_ok = False
            LOG.warning("rerun %s failed: %s", what, exc)
            return False
        with r.lock:
            r.counts.last_ok = True
        return True

    def _dropped_and_errors(self) -> tuple[int, int]:
        with self.r.lock:
            return sum(self.r.counts.dropped.values()), self.r.counts.errors

    # --- the sink ----------------------------------------------------------------------------

    def open_sink(self) -> None:
        import rerun as rr

        r, rec = self.r, self.rec
        mode = r.spec.mode
        if mode == "save":
            assert self._blueprints is not None
            path = self.file_path(self.file_index)
            path.parent.mkdir(parents=True, exist_ok=True)
            self._blueprints.save(rec, path)
            with r.lock:
                r.files.append(path)
        elif mode == "serve":
            sink = rr.GrpcServerSink(
                bind_ip=r.spec.host, port=r.spec.port, server_memory_limit=r.serve_memory_limit
            )
            rec.set_sinks(sink, default_blueprint=self._blueprint)
        else:
            rec.connect_grpc(r.spec.url, default_blueprint=self._blueprint)
        rec.send_recording_name(r.recording_name)
        self.draw.log_static(rec)
        self.open = True

    def rotate(self) -> None:
        """The next file: the same stream saved to a new file sink (the old one is finalised
        as it is replaced). The SDK's memory grows with a sink's life (here ~15 kB a frame
        over 2500 frames into one file, flat over 3100 frames in files of 100;
        rerun-io/rerun#12623). Not a new stream: the
        SDK never frees a stream Python dropped (its threads and memory stay, rerun#2116;
        ~3 MB and 2 threads a file, measured), and its sweep of such streams takes a
        global lock and flushes them all, which hangs behind any stream stuck on a sink."""
        self.rec.flush(timeout_sec=2.0)
        self.file_index += 1
        try:
            self.open_sink()
        except Exception:  # still on the old file: the next frame tries again
            self.file_index -= 1
            raise

    def sink_ready(self) -> bool:
        """save / serve: open once. connect: only while the viewer's port answers (probed at most
        every probe_interval_s), so neither connect_grpc nor log ever waits for an absent viewer."""
        r = self.r
        if r.spec.mode != "connect":
            return self.open
        now = time.monotonic()
        if now >= self.next_probe:
            self.next_probe = now + r.probe_interval_s
            ok = viewer_reachable(self._probe_host, self._probe_port)
            with r.lock:
                r.counts.viewer_ok = ok
            if ok and not self.open:
                self.guard("connecting to the viewer", self.open_sink)
        with r.lock:
            return self.open and r.counts.viewer_ok

    def check_file_sink(self) -> None:
        """The SDK's file sink reports a failed write only by a flush that times out."""
        r = self.r
        ok = self.guard(
            "writing the file (disk full?)",
            partial(self.rec.flush, timeout_sec=min(1.0, r.probe_interval_s)),
        )
        with r.lock:
            r.counts.sink_ok = ok

    # --- the storage budget ------------------------------------------------------------------

    def over_budget(self, *, resuming: bool = False) -> str | None:
        """Thin first (delete the oldest rotated files over the total cap), then say what
        is still wrong, if anything."""
        r = self.r
        if r.spec.mode != "save":
            return None
        directory = self.file_path(self.file_index).parent
        if r.max_total_bytes is not None and r.rotate_bytes is not None:
            self.prune_to_bytes(r.max_total_bytes - r.rotate_bytes)
        return storage_problem(
            directory=directory,
            files=r.paths,
            min_free_bytes=r.min_free_bytes,
            max_total_bytes=r.max_total_bytes,
            resuming=resuming,
        )

    def pause(self, reason: str) -> None:
        r = self.r
        if self.open:
            self.guard("flushing", partial(self.rec.flush, timeout_sec=1.0))
            self.guard("closing the sink", self.rec.disconnect)
        self.open, self.paused = False, True
        with r.lock:
            r.counts.paused_reason = reason
        LOG.warning("recording paused: %s; spraying and the journal go on", reason)

    def check_budget(self) -> None:
        """Free space before every frame (one statvfs), the total size and the oldest files
        every probe_interval_s; pause when over budget, resume in a new file when not."""
        r = self.r
        now = time.monotonic()
        if r.spec.mode != "save":
            return
        periodic = now >= self.next_budget_check
        if periodic:
            self.next_budget_check = now + r.probe_interval_s
        if not self.paused:
            if periodic:
                problem = self.over_budget()
            else:
                problem = storage_problem(
                    directory=self.file_path(self.file_index).parent,
                    files=(),
                    min_free_bytes=r.min_free_bytes,
                    max_total_bytes=None,
                    resuming=False,
                )
            if problem is not None:
                self.pause(problem)
            return
        if periodic and r.rotate_bytes is not None and self.over_budget(resuming=True) is None:
            self.file_index += 1 if r.files else 0
            if self.guard("reopening the file", self.open_sink):
                self.paused = False
                with r.lock:
                    r.counts.paused_reason = None
                LOG.warning("recording resumed in %s: the storage budget has room again", r.files[-1])

    # --- the files ---------------------------------------------------------------------------

    def file_path(self, index: int) -> Path:
        r = self.r
        base = r.run_dir / f"{r.recording_name}.rrd" if r.spec.path is None else r.spec.path
        if r.rotate_bytes is None:
            return base
        return base.with_name(f"{base.stem}-{index:03d}{base.suffix or '.rrd'}")

    def next_free_index(self) -> int:
        """The first rotated-file number after the files of this name already there."""
        r = self.r
        if r.spec.mode != "save" or r.rotate_bytes is None:
            return 0
        first = self.file_path(0)
        stem = first.stem[: -len("-000")]
        taken = [
            int(p.stem[len(stem) + 1 :])
            for p in first.parent.glob(f"{stem}-*{first.suffix}")
            if p.stem[len(stem) + 1 :].isdigit()
        ]
        return max(taken) + 1 if taken else 0

    def prune_files(self) -> None:
        r = self.r
        if r.max_files is None:
            return
        with r.lock:
            old = r.files[: -r.max_files]
            r.files[:] = r.files[-r.max_files :]
        for path in old:
            with contextlib.suppress(OSError):
                path.unlink()

    def prune_to_bytes(self, budget_bytes: int) -> None:
        """Delete the oldest files (never the one being written) until the rest fit ``budget_bytes``."""
        r = self.r
        with r.lock:
            files = list(r.files)
        dropped: list[Path] = []
        while len(files) > 1 and total_bytes(files) > budget_bytes:
            dropped.append(files.pop(0))
        if not dropped:
            return
        with r.lock:
            r.files[:] = [p for p in r.files if p not in dropped]
        for path in dropped:
            with contextlib.suppress(OSError):
                path.unlink()
        LOG.info(
            "recording thinned: deleted %d oldest file(s) to stay within rerun.max_total_mb", len(dropped)
        )
