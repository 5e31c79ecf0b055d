"""Where calibration views come from: a folder of images, a video file, or a live camera.

From a video or a live camera a view is kept only when the board has been held steady
(``SteadyViewSelector``: corners moved less than ``still_px`` over ``still_frames`` frames) and
differs from the views already kept (mean corner shift of at least ``new_view_px``), so a
hand-held board gives sharp, varied views and no motion blur.
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from calib.boards import BoardDetection, BoardSpec, GrayImage
from calib.errors import CalibrationError
from calib.model import FloatArray

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff")


def iter_folder(folder: Path) -> Iterator[tuple[str, GrayImage]]:
    """(file name, grey image) for every image in ``folder``, sorted by name."""
    if not folder.is_dir():
        raise CalibrationError(f"{folder}: not a folder of images", key="images")
    files = sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
    if not files:
        raise CalibrationError(f"{folder}: holds no images ({', '.join(IMAGE_SUFFIXES)})", key="images")
    for path in files:
        gray = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
        if gray is None:
            raise CalibrationError(f"{path}: cannot be read as an image", key="images")
        yield path.name, np.asarray(gray, dtype=np.uint8)


def iter_capture(source: str | int, *, max_frames: int | None = None) -> Iterator[tuple[str, GrayImage]]:
    """('frame000123', grey frame) from a video file or a camera index (``cv2.VideoCapture``)."""
    capture = cv2.VideoCapture(source)
    if not capture.isOpened():
        raise CalibrationError(f"{source!r}: cannot open this video or camera", key="source")
    try:
        index = 0
        while max_frames is None or index < max_frames:
            ok, frame = capture.read()
            if not ok or frame is None:
                break
            gray = frame if frame.ndim == 2 else cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)
            yield f"frame{index:06d}", np.asarray(gray, dtype=np.uint8)
            index += 1
    finally:
        capture.release()


def _mean_shift_px(a: FloatArray, b: FloatArray) -> float:
    return float(np.mean(np.linalg.norm(a - b, axis=1)))


@dataclass(kw_only=True)
class SteadyViewSelector:
    """Keeps a view when the board is still and new. Feed it every frame's detection."""

    still_frames: int = 8
    still_px: float = 1.0
    new_view_px: float = 40.0
    _history: list[FloatArray] = field(default_factory=list)
    _kept: list[FloatArray] = field(default_factory=list)

    def step(self, detection: BoardDetection | None) -> bool:
        """True if this frame's view should be kept."""
        if detection is None:
            self._history.clear()
            return False
        points = detection.image_points_px
        if self._history and self._history[-1].shape != points.shape:
            self._history.clear()
        self._history.append(points)
        self._history = self._history[-self.still_frames :]
        if len(self._history) < self.still_frames:
            return False
        if any(_mean_shift_px(p, points) > self.still_px for p in self._history):
            return False
        if any(k.shape == points.shape and _mean_shift_px(k, points) < self.new_view_px for k in self._kept):
            return False
        self._kept.append(points)
        self._history.clear()
        return True


def collect_steady_views(
    frames: Iterator[tuple[str, GrayImage]],
    board: BoardSpec,
    *,
    max_views: int,
    selector: SteadyViewSelector | None = None,
    on_view: Callable[[str, int], None] | None = None,
) -> tuple[dict[str, BoardDetection], tuple[int, int] | None, int]:
    """Views kept from a stream: (detections by frame name, image size, frames read)."""
    selector = selector or SteadyViewSelector()
    kept: dict[str, BoardDetection] = {}
    size: tuple[int, int] | None = None
    count = 0
    try:
        for name, gray in frames:
            count += 1
            size = size or (int(gray.shape[1]), int(gray.shape[0]))
            detection = board.detect(gray)
            if selector.step(detection):
                assert detection is not None
                kept[name] = detection
                if on_view is not None:
                    on_view(name, len(kept))
                if len(kept) >= max_views:
                    break
    except KeyboardInterrupt:
        print("stopped by the operator; calibrating with the views kept so far", file=sys.stderr)
    return kept, size, count
