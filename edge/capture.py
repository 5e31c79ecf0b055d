"""Frame sources from one URL-like string, and a grabber thread that keeps only the newest frame.

Sources (``open_source``; ``sim:FIELD.json`` / ``sim:default``, the simulated camera over a
field file, is edge.sim.camera's, opened by the simulator rig):

- ``/dev/videoN`` or ``N``: a V4L2 camera; ``gst:PIPELINE``: a GStreamer pipeline;
  ``rtsp://``, ``http(s)://``: a stream; a video file; a folder of images (sorted by name).

Every frame carries a monotonic and a wall-clock timestamp taken when it was captured.
:class:`FrameGrabber` reads in its own thread and keeps only the newest frame (inference never
works on a backlog), drops and counts corrupt, wrong-size and frozen frames, and reconnects a
lost camera with exponential back-off, reporting it; it never raises into the caller.

A source may also offer ``grab()`` (like ``cv2.VideoCapture.grab`` / ``retrieve``): it takes the
capture instant and returns a :class:`Grabbed`, whose image is made only when the consumer
retrieves it. The simulated camera (edge.sim.camera) does this, so it can run at a real camera's 30 fps while
rendering only the frames inference takes (a real sensor's DMA costs the CPU nothing either).
"""

from __future__ import annotations

import logging
import threading
import time
from collections import Counter, deque
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import cv2
import numpy as np
import numpy.typing as npt

from calib.model import CameraModel
from edge.logs import RateLimitedLog

LOG = logging.getLogger(__name__)
IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff")


class CameraError(RuntimeError):
    """A camera source cannot be opened or has ended; the message says what to check."""


@dataclass(frozen=True)
class Frame:
    index: int
    image_rgb: npt.NDArray[np.uint8]
    t_mono_ns: int
    t_wall_ns: int
    origin: str = ""
    """Where the frame came from when a camera cannot say it by itself (an image file's path)."""
    error: str = ""
    """Why the frame has no usable image, when the source knows (a truncated JPEG)."""


@dataclass(frozen=True)
class Grabbed:
    """A captured instant whose image is made on retrieval; the timestamps are the capture's."""

    index: int
    t_mono_ns: int
    t_wall_ns: int
    develop: Callable[[], npt.NDArray[np.uint8]]

    def retrieve(self) -> Frame:
        return Frame(
            index=self.index,
            image_rgb=self.develop(),
            t_mono_ns=self.t_mono_ns,
            t_wall_ns=self.t_wall_ns,
        )


class FrameSource(Protocol):
    """Something that yields frames; ``read`` returns None at the end of the source."""

    name: str

    def read(self) -> Frame | None: ...

    def close(self) -> None: ...


class OpenCVSource:
    """A V4L2 device, GStreamer pipeline, stream or video file through ``cv2.VideoCapture``."""

    def __init__(self, spec: str, *, width_px: int, height_px: int, fps: float):
        self.name = spec
        if spec.startswith("gst:"):
            cap = cv2.VideoCapture(spec[4:], cv2.CAP_GSTREAMER)
        elif spec.isdigit():
            cap = cv2.VideoCapture(int(spec), cv2.CAP_V4L2)
        else:
            cap = cv2.VideoCapture(spec)
        if not cap.isOpened():
            raise CameraError(
                f"{spec}: cannot open the camera or stream (is it connected, is the path right, "
                "does this user have access, e.g. the 'video' group?)"
            )
        if spec.isdigit() or spec.startswith("/dev/video"):
            cap.set(cv2.CAP_PROP_FRAME_WIDTH, width_px)
            cap.set(cv2.CAP_PROP_FRAME_HEIGHT, height_px)
            cap.set(cv2.CAP_PROP_FPS, fps)
        self._cap = cap
        self._index = 0

    def read(self) -> Frame | None:
        ok, bgr = self._cap.read()
        t_mono, t_wall = time.monotonic_ns(), time.time_ns()
        if not ok or bgr is None:
            return None
        self._index += 1
        rgb = np.asarray(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB) if bgr.ndim == 3 else bgr, dtype=np.uint8)
        return Frame(index=self._index - 1, image_rgb=rgb, t_mono_ns=t_mono, t_wall_ns=t_wall)

    def close(self) -> None:
        self._cap.release()


def decode_image_file(path: Path) -> tuple[npt.NDArray[np.uint8] | None, str]:
    """An image file -> (RGB uint8 [H, W, 3], "") or (None, why it cannot be used).

    A JPEG must end with its end-of-image marker (FF D9): libjpeg decodes a truncated file
    without an error, grey below the cut, and such a frame once produced a target (issue 13)."""
    try:
        data = path.read_bytes()
    except OSError as exc:
        return None, f"cannot read ({exc.strerror or exc})"
    if path.suffix.lower() in (".jpg", ".jpeg"):
        if not data.startswith(b"\xff\xd8"):
            return None, "not a JPEG (no start-of-image marker)"
        if not data.rstrip(b"\0\r\n ").endswith(b"\xff\xd9"):
            return None, "truncated JPEG (no end-of-image marker)"
    bgr = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    if bgr is None:
        return None, "not decodable"
    return np.asarray(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), np.uint8), ""


class ImageFolderSource:
    """The images of a folder in name order (or one image file: a one-frame source); a file
    that cannot be decoded (truncated or corrupt) becomes a corrupt frame, which the grabber
    drops and counts, and is logged (at most every 10 s)."""

    def __init__(self, folder: Path, *, fps: float, realtime: bool = False):
        self.name = str(folder)
        if folder.is_file():
            if folder.suffix.lower() not in IMAGE_SUFFIXES:
                raise CameraError(f"{folder}: not an image file ({', '.join(IMAGE_SUFFIXES)})")
            self._paths = [folder]
        else:
            self._paths = sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
        if not self._paths:
            raise CameraError(f"{folder}: no images ({', '.join(IMAGE_SUFFIXES)}) in this folder")
        self._rate_log = RateLimitedLog(LOG, interval_s=10.0)
        self._iter: Iterator[Path] = iter(self._paths)
        self._index = 0
        self.fps, self.realtime = fps, realtime
        self._t0 = time.monotonic()

    def read(self) -> Frame | None:
        path = next(self._iter, None)
        if path is None:
            return None
        if self.realtime:
            if self._index == 0:  # the clock starts at the first read, not at construction
                self._t0 = time.monotonic()
            delay = self._t0 + self._index / self.fps - time.monotonic()
            if delay > 0:
                time.sleep(delay)
        rgb, why = decode_image_file(path)
        t_mono, t_wall = time.monotonic_ns(), time.time_ns()
        self._index += 1
        if rgb is None:
            self._rate_log.log(logging.WARNING, "undecodable", "camera image %s dropped: %s", path, why)
        img = np.zeros((0, 0, 3), np.uint8) if rgb is None else rgb
        return Frame(
            index=self._index - 1,
            image_rgb=img,
            t_mono_ns=t_mono,
            t_wall_ns=t_wall,
            origin=str(path),
            error="" if rgb is not None else why,
        )

    def close(self) -> None:
        pass


def is_sim_source(spec: str) -> bool:
    """Whether a ``camera.source`` string names the simulated camera (``sim:FIELD``)."""
    return spec.startswith("sim:")


def source_comes_back(spec: str) -> bool:
    """Whether a source that stops is reopened: a device or a stream comes back; a simulated
    field, a file or a folder that ended has ended."""
    p = Path(spec)
    return not is_sim_source(spec) and not (p.is_dir() or p.is_file())


def open_source(spec: str, *, camera: CameraModel, fps: float, realtime: bool = True) -> FrameSource:
    """Open the real source a ``camera.source`` string names; CameraError says what is wrong.
    A ``sim:`` source is the simulator rig's (``edge.parts.open_frame_source``)."""
    w, h = camera.image_size_wh
    if is_sim_source(spec):
        raise CameraError(
            f"{spec}: the simulated camera is opened by the simulator rig "
            "(edge.parts.open_frame_source), not by edge.capture.open_source"
        )
    p = Path(spec)
    if p.is_dir() or (p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES):
        return ImageFolderSource(p, fps=fps, realtime=realtime)
    if (
        not (spec.isdigit() or spec.startswith(("gst:", "rtsp://", "http://", "https://", "/dev/")))
        and not p.exists()
    ):
        raise CameraError(
            f"{spec}: no such file, folder or device; see `nutsedge config --default` for the forms"
        )
    return OpenCVSource(spec, width_px=w, height_px=h, fps=fps)


PERIOD_WINDOW = 31
"""Intervals between frames the grabber keeps to measure the camera's period."""
PERIOD_MIN_INTERVALS = 4
"""Fewer intervals than this: the camera's nominal period (camera.fps) stands."""
NEXT_FRAME_SLACK_PERIODS = 1.5
"""A stale frame's successor is waited for until this many periods after the stale one's
capture (it is due after one)."""


@dataclass
class GrabberStats:
    frames: int = 0
    delivered: int = 0
    replaced: int = 0
    """Frames overwritten by a newer one before inference took them."""
    waited_for_fresh: int = 0
    """Turns of the loop that found the newest frame stale and waited for a newer one (whether
    or not it came in time)."""
    dropped: Counter[str] = field(default_factory=Counter)
    reconnects: int = 0
    ended: bool = False
    last_error: str = ""


class FrameGrabber:
    """Reads a source in a thread and keeps only the newest good frame.

    A source with ``grab()`` is grabbed in the thread and retrieved (its image made, then
    checked) by ``latest``, on the consumer's thread: only the frames taken are developed.

    A frame is dropped (and counted by reason) when it is empty or not uint8 RGB ("corrupt"),
    not the configured size ("wrong_size"), or bit-identical to the one before ("frozen" — a real
    sensor never repeats itself exactly). When the source fails it is closed and reopened after
    ``retry_initial_s``, doubling up to ``retry_max_s``. ``reopen`` makes a new source (None: the
    end of a finite source is final).
    """

    def __init__(
        self,
        *,
        source: FrameSource,
        size_wh: tuple[int, int],
        reopen: Any = None,
        retry_initial_s: float = 0.5,
        retry_max_s: float = 8.0,
        nominal_period_s: float | None = None,
    ):
        self._source: FrameSource | None = source
        self.nominal_period_s = nominal_period_s
        self._intervals_ns: deque[int] = deque(maxlen=PERIOD_WINDOW)
        self._last_grab_ns = 0
        self.size_wh = size_wh
        self._reopen = reopen
        self.retry_initial_s, self.retry_max_s = retry_initial_s, retry_max_s
        self.stats = GrabberStats()
        self._latest: Frame | Grabbed | None = None
        self._last_good_mono_ns = 0
        self._prev_digest: bytes | None = None
        self._cond = threading.Condition()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="frame-grabber", daemon=True)

    def start(self) -> FrameGrabber:
        self._thread.start()
        return self

    def _check(self, frame: Frame) -> str | None:
        img = frame.image_rgb
        if img.dtype != np.uint8 or img.ndim != 3 or img.shape[2] != 3 or img.size == 0:
            return "corrupt"
        if (img.shape[1], img.shape[0]) != self.size_wh:
            return "wrong_size"
        digest = img[::7, ::7].tobytes()
        frozen = digest == self._prev_digest
        self._prev_digest = digest
        return "frozen" if frozen else None

    def _run(self) -> None:
        backoff = self.retry_initial_s
        while not self._stop.is_set():
            if self._source is None:
                if self._reopen is None:
                    break
                # Every reopen waits, doubling up to retry_max_s until a good frame arrives: a
                # source that opens but yields nothing must not be reopened in a tight loop.
                if self._stop.wait(backoff):
                    break
                backoff = min(backoff * 2, self.retry_max_s)
                try:
                    self._source = self._reopen()
                    self._last_grab_ns = 0  # the gap of the reconnect is no frame interval
                    LOG.info("camera reopened", extra={"event": "camera_reopened"})
                    self.stats.reconnects += 1
                except Exception as exc:  # any failure to reopen is retried, never fatal
                    self.stats.last_error = str(exc)
                    LOG.warning("camera reopen failed, retrying in %.1f s: %s", backoff, exc)
                    continue
            grab = getattr(self._source, "grab", None)
            frame: Frame | Grabbed | None
            try:
                frame = grab() if callable(grab) else self._source.read()
            except Exception as exc:  # a driver error is a lost camera: reconnect
                self.stats.last_error = str(exc)
                frame = None
                LOG.warning("camera read failed: %s", exc)
            if frame is None:
                self._source.close()
                self._source = None
                if self._reopen is None:
                    break
                self.stats.dropped["camera_lost"] += 1
                continue
            self.stats.frames += 1
            if isinstance(frame, Frame):
                reason = self._check(frame)
                if reason is not None:
                    self.stats.dropped[reason] += 1
                    if frame.error:  # the source said why (e.g. a truncated JPEG)
                        self.stats.last_error = f"{frame.origin}: {frame.error}"
                    continue
            if isinstance(frame, Frame):
                backoff = self.retry_initial_s  # a good frame: the camera is back
            with self._cond:
                if self._latest is not None:
                    self.stats.replaced += 1
                if self._last_grab_ns:
                    self._intervals_ns.append(frame.t_mono_ns - self._last_grab_ns)
                self._last_grab_ns = frame.t_mono_ns
                self._latest = frame
                if isinstance(frame, Frame):  # a grab is good once retrieved and checked
                    self._last_good_mono_ns = frame.t_mono_ns
                self._cond.notify_all()
        with self._cond:
            self.stats.ended = True
            self._cond.notify_all()

    @property
    def period_s(self) -> float | None:
        """The camera's frame period: the median of its last intervals between frames once there
        are enough of them (a camera slower than configured is seen as it is), else the nominal."""
        with self._cond:
            if len(self._intervals_ns) >= PERIOD_MIN_INTERVALS:
                return float(np.median(self._intervals_ns)) / 1e9
        return self.nominal_period_s

    def latest(self, timeout_s: float, *, fresh_periods: float | None = None) -> Frame | None:
        """The newest unconsumed good frame, waiting up to ``timeout_s``; None if none arrived.

        ``fresh_periods``: a newest frame that was already there and has waited longer than this
        share of the camera's period (:attr:`period_s`; None, and no waiting, without a nominal
        period and before enough frames) is passed over for the next one, waited for until half
        a period after that one is due (a frame that arrives while this call waits is never
        stale); when none comes in time the older frame is taken after all. A loop slower than
        the camera otherwise takes frames that have waited up to a whole period (half on
        average).

        A grabbed frame is developed and checked here; one that fails is counted and the next
        is waited for, within the same ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        period_s = self.period_s if fresh_periods is not None else None
        while True:
            with self._cond:
                was_there = self._latest is not None
                while self._latest is None and not self.stats.ended:
                    left = deadline - time.monotonic()
                    if left <= 0:
                        return None
                    self._cond.wait(left)
                if was_there and period_s is not None and fresh_periods is not None:
                    newest = self._latest
                    assert newest is not None
                    until = min(deadline, newest.t_mono_ns / 1e9 + NEXT_FRAME_SLACK_PERIODS * period_s)
                    self._wait_for_newer(newest, fresh_periods * period_s, until)
                taken, self._latest = self._latest, None
            if taken is None:
                return None
            frame = self._retrieve(taken) if isinstance(taken, Grabbed) else taken
            if frame is not None:
                with self._cond:
                    self.stats.delivered += 1
                return frame
            if time.monotonic() >= deadline:  # failed read-outs must not hold the loop past it
                return None

    def _wait_for_newer(self, newest: Frame | Grabbed, stale_after_s: float, until_mono_s: float) -> None:
        """With the lock held: wait until a frame newer than ``newest`` arrives or
        ``until_mono_s``, if ``newest`` is older than ``stale_after_s``."""
        if (time.monotonic_ns() - newest.t_mono_ns) / 1e9 <= stale_after_s:
            return
        self.stats.waited_for_fresh += 1
        while self._latest is newest and not self.stats.ended:
            left = until_mono_s - time.monotonic()
            if left <= 0:
                return
            self._cond.wait(left)

    def _retrieve(self, grabbed: Grabbed) -> Frame | None:
        """Develop a grabbed frame and check it; None (counted) when it fails."""
        try:
            frame = grabbed.retrieve()
        except Exception as exc:  # a failed retrieval loses this frame, not the camera
            self.stats.last_error = str(exc)
            LOG.warning("camera retrieve failed: %s", exc)
            reason: str | None = "retrieve_failed"
        else:
            reason = self._check(frame)
        if reason is not None:
            with self._cond:
                self.stats.dropped[reason] += 1
            return None
        self._last_good_mono_ns = frame.t_mono_ns
        return frame

    @property
    def source(self) -> FrameSource | None:
        """The source being read (None while a lost camera is being reopened)."""
        return self._source

    @property
    def ended(self) -> bool:
        with self._cond:
            return self.stats.ended and self._latest is None

    def healthy(self, max_age_s: float) -> bool:
        """A good frame arrived within ``max_age_s`` (for a grabbing source: was retrieved and
        passed the checks; grabs whose read-out fails do not count)."""
        return (
            self._last_good_mono_ns > 0 and (time.monotonic_ns() - self._last_good_mono_ns) / 1e9 < max_age_s
        )

    def close(self) -> None:
        """Stop the thread (if it was started) and close the source; safe before ``start``."""
        self._stop.set()
        if self._thread.ident is not None:
            self._thread.join(timeout=5.0)
        if self._source is not None:
            self._source.close()
