"""What the loop hands the recorder's worker (the packets on its queues, the camera drawn in 3D)
and what the recorder reports back (``RecorderStatus``)."""

from __future__ import annotations

import threading
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from edge.recording.overlays import FloatArray, MaskInput
from edge.recording.spec import RerunMode

if TYPE_CHECKING:
    from calib.model import CameraModel


@dataclass(frozen=True, kw_only=True, eq=False)
class RecordedCamera:
    """The camera as drawn in 3D: K [3, 3] px for ``image_size_wh``, pose in the cart frame (FRD, m).

    rotation_cart_from_cam: R [3, 3], a camera-frame (OpenCV: x right, y down, z out of the lens)
        direction expressed in the cart frame (``calib.frames``).
    camera_position_cart_m: [3] camera centre in the cart frame.
    ground_z_cart_m: the ground is the plane z = ground_z_cart_m; targets are drawn on it.
    footprint_cart_m: optional [P, 2] outline of the image on the ground (x, y), drawn closed.
    """

    camera_matrix_px: FloatArray
    image_size_wh: tuple[int, int]
    rotation_cart_from_cam: FloatArray
    camera_position_cart_m: FloatArray
    ground_z_cart_m: float = 0.0
    footprint_cart_m: FloatArray | None = None

    @classmethod
    def from_model(cls, model: CameraModel) -> RecordedCamera:
        """From a ``calib.model.CameraModel``; the footprint is the image border cast on the ground."""
        w, h = model.image_size_wh
        border = np.array(
            [[u, -0.5] for u in np.linspace(-0.5, w - 0.5, 9)]
            + [[w - 0.5, v] for v in np.linspace(-0.5, h - 0.5, 7)[1:]]
            + [[u, h - 0.5] for u in np.linspace(w - 0.5, -0.5, 9)[1:]]
            + [[-0.5, v] for v in np.linspace(h - 0.5, -0.5, 7)[1:-1]]
        )
        ground = model.pixel_to_ground(border)
        footprint = ground[np.all(np.isfinite(ground), axis=1)]
        return cls(
            camera_matrix_px=np.asarray(model.camera_matrix, np.float64),
            image_size_wh=(int(w), int(h)),
            rotation_cart_from_cam=np.asarray(model.rotation_cart_from_cam, np.float64),
            camera_position_cart_m=np.asarray(model.camera_position_cart_m, np.float64),
            ground_z_cart_m=float(model.ground_z_cart_m),
            footprint_cart_m=footprint if len(footprint) >= 3 else None,
        )


@dataclass(frozen=True, kw_only=True, eq=False)
class Detections:
    """What the model saw in one frame, in that frame's pixels (the recorder scales them to the
    logged image). Every field is optional: a field left None is not drawn.

    boxes_xyxy_px [N, 4]: (u1, v1, u2, v2) of each detection; scores [N] (None: drawn as nan);
        class_ids [N], an index into the recorder's ``class_names`` (None: all class 0).
    masks: per instance ``(map [h, w], offset (u, v))`` or one frame composite (``mask_outlines_px``).
    skeletons_px: per plant, leaf segments [K, 4] (u1, v1, u2, v2) frame px (paper III-B.4); or a
        function returning them, called on the recorder's thread when the frame is drawn (the
        loop then never waits for the skeleton decoder, and a frame the recorder drops is never
        decoded).
    centres_px [N, 2]: plant centres (u, v) frame px.
    track_ids [N]: the track (target) id of each detection, -1 when it has none: its colour and label.
    peaks_px [K, 2]: the centre map's peaks (u, v) frame px, when the model has a centre map.
    """

    boxes_xyxy_px: npt.ArrayLike | None = None
    scores: npt.ArrayLike | None = None
    class_ids: npt.ArrayLike | None = None
    masks: MaskInput | None = None
    skeletons_px: Sequence[npt.ArrayLike] | Callable[[], Sequence[npt.ArrayLike]] | None = None
    centres_px: npt.ArrayLike | None = None
    track_ids: npt.ArrayLike | None = None
    peaks_px: npt.ArrayLike | None = None


@dataclass(frozen=True, kw_only=True, eq=False)
class TargetMarks:
    """The targets sent for one frame, as drawn on the ground (not ``edge.send.SentTargets``, which
    is what was sent and journalled).

    targets_cart_m [M, 2]: (x, y) m in the cart frame (FRD) at the frame's capture.
    target_ids [M]: their target ids (labels, colours, and the ``field`` map; None: unlabelled).
    target_radius_m: the spray radius, scalar or [M] (None: 0.02 m).
    """

    targets_cart_m: npt.ArrayLike
    target_ids: Sequence[int] | npt.ArrayLike | None = None
    target_radius_m: float | npt.ArrayLike | None = None


@dataclass(frozen=True, kw_only=True, eq=False)
class LoopStatus:
    """How the loop is doing at this frame, drawn under ``metrics/`` and ``link/``.

    latency_ms: milliseconds per stage; fps: frames per second; drops: cumulative counts per
    reason; link_state: e.g. "up", "no heartbeat" (logged when it changes).
    """

    latency_ms: Mapping[str, float] | None = None
    fps: float | None = None
    drops: Mapping[str, int] | None = None
    link_state: str | None = None


@dataclass(frozen=True, kw_only=True, eq=False)
class FramePacket:
    """One frame's record, as ``Recorder.log_frame`` documents its arguments."""

    frame_index: int
    capture_wall_ns: int
    image_rgb: npt.NDArray[np.uint8] | None
    detections: Detections | None
    targets: TargetMarks | None
    status: LoopStatus | None
    cart_odom_m: float | None


@dataclass(frozen=True, kw_only=True)
class FieldMapPacket:
    """The strip's truth in the map frame (simulator): plant centres [P, 2] m and the strip's extent."""

    plants_xy_m: FloatArray
    x_range_m: tuple[float, float]
    y_range_m: tuple[float, float]


@dataclass(frozen=True, kw_only=True)
class SpraysPacket:
    """Sprayed rectangles [S, 4] (x0, x1, y0, y1) m in the map frame."""

    rects_m: FloatArray


@dataclass(frozen=True, kw_only=True)
class TextPacket:
    """A line for the ``log`` entity."""

    level: str
    message: str
    wall_ns: int


@dataclass(frozen=True, kw_only=True)
class FlushPacket:
    """A flush request: ``done`` is set once what was queued before it reached the sink."""

    done: threading.Event
    timeout_s: float


@dataclass(frozen=True, kw_only=True)
class RecorderStatus:
    """What the recorder has done, for the daemon's logs and health (never raises to get it).

    healthy: the worker is alive, the last call into Rerun succeeded, and (connect) the viewer
        is reachable. The daemon keeps spraying either way; it only reports this.
    frames_dropped: per reason: "queue_full" (the worker is behind or blocked),
        "viewer_unreachable" (connect mode, nothing listening), "closed" (after ``close``).
    """

    mode: RerunMode
    healthy: bool
    frames_queued: int
    frames_logged: int
    frames_dropped: dict[str, int]
    errors: int
    last_error: str | None
    files: tuple[Path, ...]
    paused_reason: str | None = None
    """Why the recording is paused by its storage budget (None: it is not)."""


@dataclass(kw_only=True)
class Counters:
    """What the worker counts, read by ``Recorder.status`` (under the recorder's lock)."""

    queued: int = 0
    logged: int = 0
    dropped: dict[str, int] = field(default_factory=dict)
    errors: int = 0
    last_error: str | None = None
    last_ok: bool = True
    viewer_ok: bool = True
    sink_ok: bool = True
    paused_reason: str | None = None

    def drop(self, reason: str) -> None:
        self.dropped[reason] = self.dropped.get(reason, 0) + 1


STOP = object()
"""Put on the frame queue by ``Recorder.close``: the worker stops after what is queued."""
