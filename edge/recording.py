"""Rerun recording of the edge loop: one ``--rerun`` flag picks the sink, stable entity paths.

Sinks (``parse_rerun_spec``): ``save:PATH`` | ``serve[:HOST][:PORT]`` | ``connect[:URL]`` | ``off`` |
``default`` (a rotating ``.rrd`` under the run directory). ``serve`` binds to 127.0.0.1 unless a
host is given.

A viewer that is absent never slows or stops spraying. Measured with rerun-sdk 0.41 on this
machine: ``connect_grpc`` to a port where nothing listens blocks its caller for 5 s, ``disconnect``
again for 5 s, and once ~300 MB are queued ``log`` blocks its caller until a viewer appears; a
``flush`` with a timeout raises. So every call into Rerun happens on one worker thread
(``Recorder``); the daemon's thread only puts a packet on a bounded queue and never waits: a
full queue drops the frame and counts it. For ``connect`` the worker probes the viewer's TCP port
(at most every ``probe_interval_s``) and logs no frames while it is unreachable, so the SDK's
buffer does not grow. Errors from the SDK are caught on the worker, counted and exposed
(``Recorder.status()``), never raised into the loop. A file sink that can no longer write (disk
full: the SDK logs the error on its own thread and ``log`` keeps returning) is found by a flush
on the worker at most every ``probe_interval_s``; it makes the recorder unhealthy until a later
flush succeeds.

Entity paths (stable, DESIGN.md):

    /                   AnnotationContext: class id -> name and colour (1 = nutsedge); ViewCoordinates FRD
    camera              Transform3D (camera pose in the cart frame) + Pinhole (K and resolution of the
                        *logged* image), so everything under camera/ is the camera's 2D space, drawn
                        in the 3D view on the image plane of the frustum (2D and 3D linked)
    camera/image        EncodedImage (JPEG, ``jpeg_quality``) or raw Image, every ``image_every_n``
    camera/detections   Boxes2D with class_ids, labels "nutsedge #12 0.93" (#track id when known)
    camera/masks        LineStrips2D: outline of each instance's mask / P_o at half its peak
    camera/skeletons    LineStrips2D: the decoded leaf segments (paper III-B.4)
    camera/centres      Points2D: plant centres (spray points)
    world               ViewCoordinates FRD (cart frame: x forward, y right, z down, metres)
    world/footprint     LineStrips3D: the image's outline on the ground, when given
    world/targets       Points3D on the ground plane z = ground_z_cart_m, radius = spray radius,
                        labels "#id", colour from the target id
    field               ViewCoordinates FRD: the strip as a map, x = metres travelled (odometry)
    field/cart          Transform3D: the cart's pose on the map at each capture
    field/cart/footprint  LineStrips3D: the camera's footprint, carried by the cart
    field/targets/<id>  Points3D, one entity per target (latest position sent), so all stay drawn
    field/plants        Points3D: the field's true plants (simulator only), field/sprays Boxes3D:
                        what the simulated sprayer sprayed (logged at the end of the run)
    metrics/latency_ms/<stage>, metrics/fps, metrics/drops/<reason>, metrics/recorder/<counter>
                        Scalars
    link/state          TextLog, on every change
    log                 TextLog (``log_text``, ``RecorderLogHandler``)

Everything under ``camera/`` is in pixels of the *logged* image: frame pixels × ``image_scale``
(the overlays and the pinhole are scaled with the image so they line up in the 2D and 3D views).
A plant's box, outline, skeleton, centre and target share one colour, from its track (target) id,
the same in every frame.
Timelines: ``frame`` (sequence = frame index) and ``capture_time`` (timestamp of the capture).
"""

from __future__ import annotations

import contextlib
import logging
import math
import queue
import shutil
import socket
import threading
import time
import uuid
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal
from urllib.parse import urlsplit

import cv2
import numpy as np
import numpy.typing as npt

if TYPE_CHECKING:
    import rerun as rr
    import rerun.blueprint as rrb

    from calib.model import CameraModel

LOG = logging.getLogger(__name__)

FloatArray = npt.NDArray[np.float64]
RerunMode = Literal["save", "serve", "connect", "off"]
MaskInput = Sequence[tuple[npt.NDArray[Any], tuple[int, int]]] | npt.NDArray[Any]
"""Per instance ``(map [h, w], offset (u, v) px)``, or one frame composite [H, W]."""

DEFAULT_SERVE_HOST = "127.0.0.1"
DEFAULT_PORT = 9876
DEFAULT_CONNECT_URL = f"rerun+http://127.0.0.1:{DEFAULT_PORT}/proxy"
_URL_SCHEMES = ("rerun://", "rerun+http://", "rerun+https://")

SPEC_FORMS = (
    "save:PATH (an .rrd file)",
    "serve[:HOST][:PORT] (a gRPC server, 127.0.0.1:9876 unless given)",
    "connect[:URL] (a viewer, e.g. connect:rerun+http://192.168.1.5:9876/proxy)",
    "off",
    "default (a rotating .rrd under the run directory)",
)

# Entity paths, in one place so the blueprint, the daemon and the tests agree.
PATH_IMAGE = "camera/image"
PATH_DETECTIONS = "camera/detections"
PATH_MASKS = "camera/masks"
PATH_SKELETONS = "camera/skeletons"
PATH_CENTRES = "camera/centres"
PATH_WORLD = "world"
PATH_CAMERA_3D = "camera"
"""The pinhole: the parent of camera/image and the overlays (Rerun links 2D and 3D through it)."""
PATH_FOOTPRINT = "world/footprint"
PATH_TARGETS = "world/targets"
PATH_FIELD = "field"
PATH_FIELD_CART = "field/cart"
PATH_FIELD_TARGETS = "field/targets"
"""One entity: the newest MAP_TARGETS targets sent, where each was sent (:class:`MapTargets`)."""
PATH_FIELD_PLANTS = "field/plants"
PATH_FIELD_SPRAYS = "field/sprays"
PATH_LATENCY = "metrics/latency_ms"
PATH_FPS = "metrics/fps"
PATH_DROPS = "metrics/drops"
PATH_RECORDER = "metrics/recorder"
PATH_LINK = "link/state"
PATH_LOG = "log"

MAP_TARGETS = 256
"""Targets the map shows at once (~85 s of the demo field's plants at 1 m/s; older ones are in
the recording's earlier frames). One entity path per target, as before, grew the Rerun SDK for
every target ever sent, for the life of the stream (issue 13; rerun-sdk 0.41, one file sink,
50 000 one-point ``Points3D`` logs: RSS +21 MB on one entity, +35 MB over 256 entities, +158 MB
over 50 000 entities, ~3 kB each, in steps)."""

TIMELINE_FRAME = "frame"
TIMELINE_CAPTURE = "capture_time"

# One colour per plant index (cycled), so a plant's box, outline, skeleton and centre match.
_PALETTE = np.array(
    [
        [255, 99, 71],
        [65, 105, 225],
        [255, 215, 0],
        [50, 205, 50],
        [238, 130, 238],
        [0, 206, 209],
        [255, 140, 0],
        [186, 85, 211],
    ],
    dtype=np.uint8,
)


class RerunSpecError(ValueError):
    """A ``--rerun`` value that is none of the allowed forms; the message lists them."""


@dataclass(frozen=True, kw_only=True)
class RerunSpec:
    """Where the recording goes.

    mode: "save" (a file; ``path`` None means the default rotating file under the run
        directory), "serve" (a gRPC server on ``host``:``port``), "connect" (a viewer at ``url``),
        "off".
    """

    mode: RerunMode
    path: Path | None = None
    host: str = DEFAULT_SERVE_HOST
    port: int = DEFAULT_PORT
    url: str = DEFAULT_CONNECT_URL


def _spec_error(spec: str, why: str) -> RerunSpecError:
    forms = "\n  ".join(SPEC_FORMS)
    return RerunSpecError(f"--rerun {spec!r}: {why}. Allowed forms:\n  {forms}")


def _parse_port(spec: str, text: str) -> int:
    if not text.isdigit() or not 0 < int(text) < 65536:
        raise _spec_error(spec, f"port {text!r} is not a number in 1..65535")
    return int(text)


def parse_rerun_spec(spec: str, *, run_dir: str | Path | None = None) -> RerunSpec:
    """Parse ``save:PATH | serve[:HOST][:PORT] | connect[:URL] | off | default``.

    ``serve:9000`` and ``serve:0.0.0.0:9000`` and ``serve:0.0.0.0`` are all accepted; a bare
    ``serve`` binds 127.0.0.1:9876 (only this machine can connect). ``connect`` without a URL
    means the viewer on this machine. ``default`` writes ``RUN_DIR/recording.rrd`` when
    ``run_dir`` is given (else the Recorder's run directory decides). Raises ``RerunSpecError``
    naming the allowed forms.
    """
    text = spec.strip()
    head, sep, rest = text.partition(":")
    if text in ("off", "none"):
        return RerunSpec(mode="off")
    if text == "default":
        return RerunSpec(mode="save", path=None if run_dir is None else Path(run_dir) / "recording.rrd")
    if head == "save":
        if not rest:
            raise _spec_error(spec, "save needs a path, e.g. save:runs/field.rrd")
        return RerunSpec(mode="save", path=Path(rest).expanduser())
    if head == "serve":
        if not sep:
            return RerunSpec(mode="serve")
        if not rest:
            raise _spec_error(spec, "serve: needs a host and/or port after the colon")
        host, _, port_text = rest.rpartition(":")
        if not host and rest.isdigit():
            return RerunSpec(mode="serve", port=_parse_port(spec, rest))
        if not host:  # "serve:HOST"
            return RerunSpec(mode="serve", host=rest)
        return RerunSpec(mode="serve", host=host.strip("[]"), port=_parse_port(spec, port_text))
    if head == "connect":
        if not sep:
            return RerunSpec(mode="connect")
        if not rest.startswith(_URL_SCHEMES):
            raise _spec_error(spec, f"the viewer URL must start with one of {', '.join(_URL_SCHEMES)}")
        if urlsplit(rest).hostname is None:
            raise _spec_error(spec, f"the viewer URL {rest!r} has no host")
        return RerunSpec(mode="connect", url=rest)
    raise _spec_error(spec, "unknown form")


def _url_host_port(url: str) -> tuple[str, int]:
    parts = urlsplit(url)
    port = parts.port
    if port is None:
        port = 80 if parts.scheme == "rerun+http" else 443
    return parts.hostname or "127.0.0.1", port


def viewer_reachable(host: str, port: int, *, timeout_s: float = 0.3) -> bool:
    """True when something accepts a TCP connection on host:port (the viewer's gRPC port)."""
    try:
        with socket.create_connection((host, port), timeout=timeout_s):
            return True
    except OSError:
        return False


# --- pure conversions (frame pixels -> logged-image pixels), empty input allowed -------------


def scale_uv_px(uv_px: npt.ArrayLike, scale: float) -> FloatArray:
    """(u, v) frame px [N, 2] -> logged-image px [N, 2]: the point u is at u·s (pixel edges scale)."""
    uv = np.asarray(uv_px, dtype=np.float64).reshape(-1, 2)
    return uv * scale


def skeleton_strips_px(
    skeletons_px: Sequence[npt.ArrayLike], scale: float
) -> tuple[list[FloatArray], npt.NDArray[np.int64]]:
    """Leaf segments per plant ([K, 4] u1, v1, u2, v2 frame px) -> 2-point strips and their plant index."""
    strips: list[FloatArray] = []
    plant: list[int] = []
    for i, seg in enumerate(skeletons_px):
        s = np.asarray(seg, dtype=np.float64).reshape(-1, 4) * scale
        strips.extend(s.reshape(-1, 2, 2))
        plant.extend([i] * len(s))
    return strips, np.asarray(plant, dtype=np.int64)


def mask_outlines_px(
    masks: MaskInput,
    scale: float,
    *,
    level: float = 0.5,
) -> tuple[list[FloatArray], npt.NDArray[np.int64]]:
    """Outlines of masks or P_o, in logged-image px, with the instance index of each outline.

    ``masks`` is either one ``(map [h, w], offset (u, v) px)`` per instance (what
    ``edge.skeleton.box_map_from_roi`` returns: a probability map over the box) or one frame
    composite [H, W]: integer instance labels (0 = background, i + 1 = instance i) or a float map.
    A float map is cut at ``level`` × its own peak, so a sigmoid mask (peak ~1) and a KL-trained
    P_o (eq. (5)-(6), peak well below 1) both outline the plant. Map pixel (col, row) is the
    point (col + 0.5, row + 0.5) of the map (the labels' convention, train/synth/nspm.py).
    """
    outlines: list[FloatArray] = []
    owner: list[int] = []

    def add(binary: npt.NDArray[np.uint8], offset: tuple[int, int], index: int) -> None:
        contours, _ = cv2.findContours(binary, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        for c in contours:
            if len(c) < 2:
                continue
            pts = c.reshape(-1, 2).astype(np.float64) + 0.5 + np.asarray(offset, np.float64)
            outlines.append(np.vstack([pts, pts[:1]]) * scale)
            owner.append(index)

    def cut(prob: npt.NDArray[Any]) -> npt.NDArray[np.uint8]:
        peak = float(prob.max()) if prob.size else 0.0
        if not peak > 0:
            return np.zeros(prob.shape, np.uint8)
        return (prob >= level * peak).astype(np.uint8)

    if isinstance(masks, np.ndarray):
        frame = masks
        if frame.size == 0:
            return outlines, np.zeros(0, np.int64)
        if np.issubdtype(frame.dtype, np.integer):
            for label in np.unique(frame):
                if label > 0:
                    add((frame == label).astype(np.uint8), (0, 0), int(label) - 1)
        else:
            add(cut(frame.astype(np.float32)), (0, 0), 0)
    else:
        for i, (prob, offset) in enumerate(masks):
            arr = np.asarray(prob, dtype=np.float32)
            if arr.ndim == 2 and arr.size:
                add(cut(arr), (int(offset[0]), int(offset[1])), i)
    return outlines, np.asarray(owner, dtype=np.int64)


def plant_colours(indices: npt.ArrayLike) -> npt.NDArray[np.uint8]:
    """RGB [N, 3] colour of each plant index or track id (cycled palette); a negative one (no
    track) is grey."""
    idx = np.asarray(indices, dtype=np.int64).reshape(-1)
    out = _PALETTE[idx % len(_PALETTE)]
    out[idx < 0] = _NO_TRACK_RGB
    return out


_NO_TRACK_RGB = np.array([160, 160, 160], np.uint8)
NUTSEDGE_RGB = (50, 205, 50)
"""The class colour in the annotation context (instances take their track's colour)."""


def _owner_colours(owner: npt.ArrayLike, track_ids: npt.NDArray[np.int64] | None) -> npt.NDArray[np.uint8]:
    """Colours of items owned by detection ``owner`` [K]: by that detection's track id if known."""
    own = np.asarray(owner, np.int64).reshape(-1)
    if track_ids is None or len(track_ids) == 0:
        return plant_colours(own)
    return plant_colours(np.where(own < len(track_ids), track_ids[np.minimum(own, len(track_ids) - 1)], -1))


def encode_jpeg(image_rgb: npt.NDArray[np.uint8], quality: int) -> bytes:
    """RGB (or grey) uint8 -> JPEG bytes (OpenCV, faster than the SDK's PIL ``compress``)."""
    img = image_rgb if image_rgb.ndim == 2 else cv2.cvtColor(image_rgb, cv2.COLOR_RGB2BGR)
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise ValueError(f"JPEG encoding failed for an image of shape {image_rgb.shape}")
    return buf.tobytes()


# --- the map's targets ---------------------------------------------------------------------


class MapTargets:
    """The newest ``capacity`` targets sent, by target id, in the field-map frame (metres).

    A target sent again (its track moved) moves to where it was sent last and counts as the
    newest; past ``capacity`` the oldest is forgotten, so a shift of targets stays bounded."""

    def __init__(self, *, capacity: int = MAP_TARGETS) -> None:
        if capacity < 1:
            raise ValueError(f"capacity: must be >= 1, got {capacity}")
        self.capacity = capacity
        self._xyz_m: dict[int, tuple[float, float, float]] = {}  # insertion order: oldest first
        self._radius_m: dict[int, float] = {}

    def __len__(self) -> int:
        return len(self._xyz_m)

    def add(self, target_id: int, xyz_map_m: Sequence[float], radius_m: float) -> None:
        """Note one target sent at ``xyz_map_m`` (x along the strip, y across, z ground)."""
        self._xyz_m.pop(target_id, None)
        self._radius_m.pop(target_id, None)
        self._xyz_m[target_id] = (float(xyz_map_m[0]), float(xyz_map_m[1]), float(xyz_map_m[2]))
        self._radius_m[target_id] = float(radius_m)
        while len(self._xyz_m) > self.capacity:
            oldest = next(iter(self._xyz_m))
            del self._xyz_m[oldest], self._radius_m[oldest]

    def ids(self) -> list[int]:
        """Target ids held, oldest first."""
        return list(self._xyz_m)

    def xyz_m(self) -> FloatArray:
        """FloatArray[N, 3] of the targets held, in :meth:`ids` order."""
        return np.asarray(list(self._xyz_m.values()), np.float64).reshape(-1, 3)

    def radii_m(self) -> FloatArray:
        """FloatArray[N] of their spray radii."""
        return np.asarray(list(self._radius_m.values()), np.float64)


# --- what the loop hands over ---------------------------------------------------------------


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
class _Frame:
    frame_index: int
    capture_wall_ns: int
    image_rgb: npt.NDArray[np.uint8] | None
    boxes_xyxy_px: npt.ArrayLike | None
    scores: npt.ArrayLike | None
    class_ids: npt.ArrayLike | None
    masks: MaskInput | None
    skeletons_px: Sequence[npt.ArrayLike] | None
    centres_px: npt.ArrayLike | None
    targets_cart_m: npt.ArrayLike | None
    target_ids: Sequence[int] | npt.ArrayLike | None
    target_radius_m: float | npt.ArrayLike | None
    latency_ms: Mapping[str, float] | None
    fps: float | None
    drops: Mapping[str, int] | None
    link_state: str | None
    track_ids: npt.ArrayLike | None = None
    cart_odom_m: float | None = None


@dataclass(frozen=True, kw_only=True)
class _FieldMap:
    """The strip's truth in the map frame (simulator): plant centres [P, 2] m and the strip's extent."""

    plants_xy_m: FloatArray
    x_range_m: tuple[float, float]
    y_range_m: tuple[float, float]


@dataclass(frozen=True, kw_only=True)
class _Sprays:
    """Sprayed rectangles [S, 4] (x0, x1, y0, y1) m in the map frame."""

    rects_m: FloatArray


@dataclass(frozen=True, kw_only=True)
class _Text:
    level: str
    message: str
    wall_ns: int


@dataclass(frozen=True, kw_only=True)
class _Flush:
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
class _Counters:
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


_STOP = object()
RESUME_MARGIN = 1.25
"""A recording paused for free space resumes when free space is this many times the floor."""


def storage_problem(
    *,
    directory: Path,
    files: Sequence[Path],
    min_free_bytes: int | None,
    max_total_bytes: int | None,
    resuming: bool,
) -> str | None:
    """Why a recording in ``directory`` over ``files`` breaks its storage budget (None: it does not)."""
    if min_free_bytes is not None:
        try:
            free = shutil.disk_usage(directory).free
        except OSError as exc:
            return f"cannot read free space under {directory} ({exc})"
        floor = min_free_bytes * (RESUME_MARGIN if resuming else 1.0)
        if free < floor:
            return (
                f"{free / 1e6:.1f} MB free under {directory}, below the floor of {floor / 1e6:.1f} MB "
                "(rerun.min_free_mb): the recording yields the disk to the target journal"
            )
    if max_total_bytes is not None:
        total = _total_bytes(files)
        if total >= max_total_bytes:
            return (
                f"the recording's files hold {total / 1e6:.1f} MB, at its cap of "
                f"{max_total_bytes / 1e6:.1f} MB (rerun.max_total_mb)"
            )
    return None


def _total_bytes(files: Sequence[Path]) -> int:
    total = 0
    for path in files:
        with contextlib.suppress(OSError):
            total += path.stat().st_size
    return total


def default_blueprint() -> rrb.Blueprint:
    """Camera with overlays (left), ground in 3D and the time series (right), logs below."""
    import rerun.blueprint as rrb

    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                rrb.Spatial2DView(origin="camera", name="camera: detections, masks, skeletons, centres"),
                rrb.TextLogView(
                    origin="/", contents=[f"{PATH_LOG}/**", f"{PATH_LINK}/**"], name="log and link"
                ),
                row_shares=[3, 1],
            ),
            rrb.Vertical(
                rrb.Spatial3DView(
                    origin="/",
                    contents=[f"{PATH_WORLD}/**", f"{PATH_CAMERA_3D}/**"],
                    name="cart frame FRD (m): camera frustum with the image, targets on the ground",
                ),
                rrb.Spatial3DView(
                    origin=PATH_FIELD, name="map of the strip (odometry, m): cart, targets, plants, sprays"
                ),
                rrb.TimeSeriesView(origin=PATH_LATENCY, name="latency per stage (ms)"),
                rrb.TimeSeriesView(
                    origin="metrics",
                    contents=[f"{PATH_FPS}/**", f"{PATH_DROPS}/**", f"{PATH_RECORDER}/**"],
                    name="fps, drops",
                ),
                row_shares=[2, 2, 1, 1],
            ),
            column_shares=[3, 2],
        ),
        rrb.TimePanel(timeline=TIMELINE_FRAME),
        collapse_panels=False,
    )


class _BlueprintPerFile:
    """Saves a stream to a file with the default blueprint, from one blueprint stream for all files.

    ``RecordingStream.save(path, default_blueprint=...)`` makes a new blueprint stream each time,
    which the SDK never frees (2 threads and their memory per file, rerun-io/rerun#2116). Here
    the blueprint is logged again into one stream's fresh memory sink for each file and that
    storage handed to the file sink (the SDK's own ``rerun.sinks.save``, minus the new stream);
    every file still opens with the layout. The private calls live in ``edge.rerun_compat``; if
    this SDK's internals differ, it falls back to the public call (and the leak) with a warning.
    """

    def __init__(self, application_id: str, blueprint: rrb.BlueprintLike) -> None:
        self.application_id = application_id
        self.blueprint = blueprint
        self._stream: Any = None
        self._files = 0
        self._broken = False

    def save(self, rec: rr.RecordingStream, path: Path) -> None:
        if not self._broken:
            try:
                from edge import rerun_compat

                if self._stream is None:
                    self._stream = rerun_compat.new_blueprint_stream(self.application_id)
                storage = rerun_compat.blueprint_storage(self._stream, self.blueprint, sequence=self._files)
                self._files += 1
                rerun_compat.save_with_blueprint(rec, path, storage)
                return
            except Exception as exc:  # another SDK's internals: the public path from now on
                self._broken = True
                LOG.warning(
                    "rerun blueprint reuse unavailable (%s: %s); each file adds a blueprint stream",
                    type(exc).__name__,
                    exc,
                )
        rec.save(path, default_blueprint=self.blueprint)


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
        self._recording_name = recording_name or time.strftime("nutsedge-%Y%m%d-%H%M%S")
        self._camera = camera
        self._blueprint_arg = blueprint
        self._lock = threading.Lock()
        self._counts = _Counters()
        self._files: list[Path] = []
        self._closed = False
        self._link_state: str | None = None
        self._field_map: _FieldMap | None = None
        self._map_targets = MapTargets()  # the writer thread's only
        self._queue: queue.Queue[object] = queue.Queue(maxsize=queue_frames)
        # Text and camera packets go to their own small queue so a frame backlog never drops them first.
        self._side: queue.Queue[object] = queue.Queue(maxsize=256)
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        if self.spec.mode != "off":
            self._thread = threading.Thread(target=self._run, name="rerun-recorder", daemon=True)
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
        boxes_xyxy_px: npt.ArrayLike | None = None,
        scores: npt.ArrayLike | None = None,
        class_ids: npt.ArrayLike | None = None,
        masks: MaskInput | None = None,
        skeletons_px: Sequence[npt.ArrayLike] | None = None,
        centres_px: npt.ArrayLike | None = None,
        targets_cart_m: npt.ArrayLike | None = None,
        target_ids: Sequence[int] | npt.ArrayLike | None = None,
        target_radius_m: float | npt.ArrayLike | None = None,
        latency_ms: Mapping[str, float] | None = None,
        fps: float | None = None,
        drops: Mapping[str, int] | None = None,
        link_state: str | None = None,
        track_ids: npt.ArrayLike | None = None,
        cart_odom_m: float | None = None,
    ) -> bool:
        """Queue one frame's record; True if queued, False if dropped (off, closed, queue full).

        image_rgb: uint8 [H, W, 3] RGB (or [H, W] grey) frame.
        boxes_xyxy_px [N, 4], scores [N], class_ids [N] (index into ``class_names``): detections.
        masks: per instance ``(map [h, w], offset (u, v))`` or one frame composite (``mask_outlines_px``).
        skeletons_px: per plant, leaf segments [K, 4] (u1, v1, u2, v2) frame px (paper III-B.4).
        centres_px [N, 2]: plant centres (u, v) frame px.
        targets_cart_m [M, 2] (x, y) cart frame, target_ids [M], target_radius_m scalar or [M].
        latency_ms: per stage; drops: cumulative counts per reason; link_state: e.g. "up", "no heartbeat".
        track_ids [N]: the track (target) id of each detection, -1 when it has none: its colour and label.
        cart_odom_m: the cart's odometry (m travelled) at capture: its pose on the ``field`` map, where
        the targets are drawn too.
        """
        if self._thread is None:
            return False
        if self._closed:
            self._count_drop("closed")
            return False
        packet = _Frame(
            frame_index=int(frame_index),
            capture_wall_ns=int(capture_wall_ns),
            image_rgb=image_rgb,
            boxes_xyxy_px=boxes_xyxy_px,
            scores=scores,
            class_ids=class_ids,
            masks=masks,
            skeletons_px=skeletons_px,
            centres_px=centres_px,
            targets_cart_m=targets_cart_m,
            target_ids=target_ids,
            target_radius_m=target_radius_m,
            latency_ms=latency_ms,
            fps=fps,
            drops=drops,
            link_state=link_state,
            track_ids=track_ids,
            cart_odom_m=cart_odom_m,
        )
        try:
            self._queue.put_nowait(packet)
        except queue.Full:
            self._count_drop("queue_full")
            return False
        with self._lock:
            self._counts.queued += 1
        return True

    def log_text(self, level: str, message: str) -> bool:
        """Queue a line for the ``log`` entity (TextLog); False if dropped."""
        return self._put_side(_Text(level=level.upper(), message=message, wall_ns=time.time_ns()))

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
            _FieldMap(
                plants_xy_m=np.asarray(plants_xy_m, np.float64).reshape(-1, 2),
                x_range_m=(float(x_range_m[0]), float(x_range_m[1])),
                y_range_m=(float(y_range_m[0]), float(y_range_m[1])),
            )
        )

    def log_sprays(self, rects_m: npt.ArrayLike) -> bool:
        """What was sprayed: rectangles [S, 4] (x0, x1, y0, y1) m in the map frame (``field/sprays``)."""
        return self._put_side(_Sprays(rects_m=np.asarray(rects_m, np.float64).reshape(-1, 4)))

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
            self._queue.put(_Flush(done=done, timeout_s=timeout_s), timeout=timeout_s)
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
        self._stop.set()
        self._wake.set()
        with contextlib.suppress(queue.Full):
            self._queue.put_nowait(_STOP)
        self._thread.join(timeout_s)
        if self._thread.is_alive():
            import rerun as rr

            LOG.warning("rerun recorder did not stop within %.1f s; leaving it behind", timeout_s)
            rr.unregister_shutdown()
            return False
        return True

    def status(self) -> RecorderStatus:
        with self._lock:
            c = self._counts
            alive = self._thread is not None and self._thread.is_alive()
            return RecorderStatus(
                mode=self.spec.mode,
                healthy=self.spec.mode == "off" or (alive and c.last_ok and c.viewer_ok and c.sink_ok),
                frames_queued=c.queued,
                frames_logged=c.logged,
                frames_dropped=dict(c.dropped),
                errors=c.errors,
                last_error=c.last_error,
                files=tuple(self._files),
                paused_reason=c.paused_reason,
            )

    @property
    def paths(self) -> tuple[Path, ...]:
        """The .rrd files written so far (oldest first; pruned ones left out)."""
        with self._lock:
            return tuple(self._files)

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
            self._side.put_nowait(item)
        except queue.Full:
            self._count_drop("side_queue_full")
            return False
        self._wake.set()
        return True

    def _count_drop(self, reason: str) -> None:
        with self._lock:
            self._counts.drop(reason)

    # --- the worker: the only thread that calls Rerun ----------------------------------------

    def _guard(self, what: str, fn: Callable[[], object]) -> bool:
        try:
            fn()
        except Exception as exc:  # the SDK's errors must never reach the loop; counted instead
            with self._lock:
                self._counts.errors += 1
                self._counts.last_error = f"{what}: {type(exc).__name__}: {exc}"
                self._counts.last_ok = False
            LOG.warning("rerun %s failed: %s", what, exc)
            return False
        with self._lock:
            self._counts.last_ok = True
        return True

    def _file_path(self, index: int) -> Path:
        base = self.run_dir / f"{self._recording_name}.rrd" if self.spec.path is None else self.spec.path
        if self.rotate_bytes is None:
            return base
        return base.with_name(f"{base.stem}-{index:03d}{base.suffix or '.rrd'}")

    def _run(self) -> None:
        import rerun as rr

        recording_id = uuid.uuid4()
        rec = rr.RecordingStream(self.application_id, recording_id=recording_id)
        blueprint = self._blueprint_arg if self._blueprint_arg is not None else default_blueprint()
        blueprints = _BlueprintPerFile(self.application_id, blueprint)
        state = {
            "file_index": self._next_free_index(),
            "next_probe": 0.0,
            "next_sink_check": 0.0,
            "next_budget_check": 0.0,
            "open": False,
            "paused": False,
        }
        probe_host, probe_port = _url_host_port(self.spec.url)

        def open_sink() -> None:
            mode = self.spec.mode
            if mode == "save":
                path = self._file_path(int(state["file_index"]))
                path.parent.mkdir(parents=True, exist_ok=True)
                blueprints.save(rec, path)
                with self._lock:
                    self._files.append(path)
            elif mode == "serve":
                sink = rr.GrpcServerSink(
                    bind_ip=self.spec.host, port=self.spec.port, server_memory_limit=self.serve_memory_limit
                )
                rec.set_sinks(sink, default_blueprint=blueprint)
            else:
                rec.connect_grpc(self.spec.url, default_blueprint=blueprint)
            rec.send_recording_name(self._recording_name)
            self._log_static(rec)
            state["open"] = True

        def rotate() -> None:
            """The next file: the same stream saved to a new file sink (the old one is finalised
            as it is replaced). The SDK's memory grows with a sink's life (here ~15 kB a frame
            over 2500 frames into one file, flat over 3100 frames in files of 100;
            rerun-io/rerun#12623). Not a new stream: the
            SDK never frees a stream Python dropped (its threads and memory stay, rerun#2116;
            ~3 MB and 2 threads a file, measured), and its sweep of such streams takes a
            global lock and flushes them all, which hangs behind any stream stuck on a sink."""
            rec.flush(timeout_sec=2.0)
            state["file_index"] = int(state["file_index"]) + 1
            try:
                open_sink()
            except Exception:  # still on the old file: the next frame tries again
                state["file_index"] = int(state["file_index"]) - 1
                raise

        def sink_ready() -> bool:
            """save / serve: open once. connect: only while the viewer's port answers (probed at most
            every probe_interval_s), so neither connect_grpc nor log ever waits for an absent viewer."""
            if self.spec.mode != "connect":
                return bool(state["open"])
            now = time.monotonic()
            if now >= float(state["next_probe"]):
                state["next_probe"] = now + self.probe_interval_s
                ok = viewer_reachable(probe_host, probe_port)
                with self._lock:
                    self._counts.viewer_ok = ok
                if ok and not state["open"]:
                    self._guard("connecting to the viewer", open_sink)
            with self._lock:
                return bool(state["open"]) and self._counts.viewer_ok

        def over_budget(*, resuming: bool = False) -> str | None:
            """Thin first (delete the oldest rotated files over the total cap), then say what
            is still wrong, if anything."""
            if self.spec.mode != "save":
                return None
            directory = self._file_path(int(state["file_index"])).parent
            if self.max_total_bytes is not None and self.rotate_bytes is not None:
                self._prune_to_bytes(self.max_total_bytes - self.rotate_bytes)
            return storage_problem(
                directory=directory,
                files=self.paths,
                min_free_bytes=self.min_free_bytes,
                max_total_bytes=self.max_total_bytes,
                resuming=resuming,
            )

        def pause(reason: str) -> None:
            if state["open"]:
                self._guard("flushing", partial(rec.flush, timeout_sec=1.0))
                self._guard("closing the sink", rec.disconnect)
            state["open"], state["paused"] = False, True
            with self._lock:
                self._counts.paused_reason = reason
            LOG.warning("recording paused: %s; spraying and the journal go on", reason)

        def check_budget() -> None:
            """Free space before every frame (one statvfs), the total size and the oldest files
            every probe_interval_s; pause when over budget, resume in a new file when not."""
            now = time.monotonic()
            if self.spec.mode != "save":
                return
            periodic = now >= float(state["next_budget_check"])
            if periodic:
                state["next_budget_check"] = now + self.probe_interval_s
            if not state["paused"]:
                if periodic:
                    problem = over_budget()
                else:
                    problem = storage_problem(
                        directory=self._file_path(int(state["file_index"])).parent,
                        files=(),
                        min_free_bytes=self.min_free_bytes,
                        max_total_bytes=None,
                        resuming=False,
                    )
                if problem is not None:
                    pause(problem)
                return
            if periodic and self.rotate_bytes is not None and over_budget(resuming=True) is None:
                state["file_index"] = int(state["file_index"]) + (1 if self._files else 0)
                if self._guard("reopening the file", open_sink):
                    state["paused"] = False
                    with self._lock:
                        self._counts.paused_reason = None
                    LOG.warning("recording resumed in %s: the storage budget has room again", self._files[-1])

        def check_file_sink() -> None:
            """The SDK's file sink reports a failed write only by a flush that times out."""
            ok = self._guard(
                "writing the file (disk full?)",
                partial(rec.flush, timeout_sec=min(1.0, self.probe_interval_s)),
            )
            with self._lock:
                self._counts.sink_ok = ok

        def handle(item: object) -> None:
            if isinstance(item, _Frame):
                check_budget()
                if state["paused"]:
                    self._count_drop("storage_budget")
                    return
                if not sink_ready():
                    self._count_drop("viewer_unreachable" if self.spec.mode == "connect" else "sink_closed")
                    return
                if self._guard("logging a frame", partial(self._log_frame, rec, item)):
                    with self._lock:
                        self._counts.logged += 1
                if self.spec.mode == "save" and time.monotonic() >= float(state["next_sink_check"]):
                    state["next_sink_check"] = time.monotonic() + self.probe_interval_s
                    check_file_sink()
                if self.spec.mode == "save" and self.rotate_bytes is not None:
                    try:
                        size = self._file_path(int(state["file_index"])).stat().st_size
                    except OSError:
                        size = 0
                    if size >= self.rotate_bytes:
                        problem = over_budget()
                        if problem is not None:
                            pause(problem)
                        elif self._guard("rotating the file", rotate):
                            self._prune_files()
            elif isinstance(item, _Text):
                if sink_ready():
                    self._guard("logging text", partial(self._log_text, rec, item))
            elif isinstance(item, RecordedCamera):
                self._camera = item
                if state["open"]:
                    self._guard("logging the camera", partial(self._log_static, rec))
            elif isinstance(item, _FieldMap):
                self._field_map = item
                if state["open"]:
                    self._guard("logging the field map", partial(self._log_field_map, rec, item))
            elif isinstance(item, _Sprays):
                if sink_ready():
                    self._guard("logging the sprays", partial(self._log_sprays, rec, item))
            elif isinstance(item, _Flush):
                if state["open"]:
                    self._guard("flushing", partial(rec.flush, timeout_sec=item.timeout_s))
                item.done.set()

        with self._lock:
            self._counts.viewer_ok = self.spec.mode != "connect"
        problem = over_budget()
        if problem is not None:
            state["next_budget_check"] = time.monotonic() + self.probe_interval_s
            pause(problem)
        elif self.spec.mode != "connect" and not self._guard("opening the sink", open_sink):
            LOG.warning("rerun sink %s could not be opened; recording nothing", self.spec)
        while (item := self._next_item()) is not _STOP:
            handle(item)
        # Log what is still queued (bounded by the queue sizes), then finalise the file's footer.
        for q in (self._side, self._queue):
            while True:
                try:
                    handle(q.get_nowait())
                except queue.Empty:
                    break
        if state["open"]:
            self._guard("flushing", partial(rec.flush, timeout_sec=2.0))
            self._guard("closing the sink", rec.disconnect)
        with self._lock:
            self._counts.viewer_ok = False

    def _next_item(self) -> object:
        while True:
            try:
                return self._side.get_nowait()
            except queue.Empty:
                pass
            try:
                return self._queue.get(timeout=0.05)
            except queue.Empty:
                if self._stop.is_set() and self._side.empty():
                    return _STOP

    def _prune_files(self) -> None:
        if self.max_files is None:
            return
        with self._lock:
            old = self._files[: -self.max_files]
            self._files = self._files[-self.max_files :]
        for path in old:
            with contextlib.suppress(OSError):
                path.unlink()

    def _next_free_index(self) -> int:
        """The first rotated-file number after the files of this name already there."""
        if self.spec.mode != "save" or self.rotate_bytes is None:
            return 0
        first = self._file_path(0)
        stem = first.stem[: -len("-000")]
        taken = [
            int(p.stem[len(stem) + 1 :])
            for p in first.parent.glob(f"{stem}-*{first.suffix}")
            if p.stem[len(stem) + 1 :].isdigit()
        ]
        return max(taken) + 1 if taken else 0

    def _prune_to_bytes(self, budget_bytes: int) -> None:
        """Delete the oldest files (never the one being written) until the rest fit ``budget_bytes``."""
        with self._lock:
            files = list(self._files)
        dropped: list[Path] = []
        while len(files) > 1 and _total_bytes(files) > budget_bytes:
            dropped.append(files.pop(0))
        if not dropped:
            return
        with self._lock:
            self._files = [p for p in self._files if p not in dropped]
        for path in dropped:
            with contextlib.suppress(OSError):
                path.unlink()
        LOG.info(
            "recording thinned: deleted %d oldest file(s) to stay within rerun.max_total_mb", len(dropped)
        )

    def _log_static(self, rec: rr.RecordingStream) -> None:
        import rerun as rr

        rec.log("/", rr.ViewCoordinates.FRD, static=True)
        rec.log(
            "/",
            rr.AnnotationContext(
                [
                    rr.AnnotationInfo(id=i, label=name, color=NUTSEDGE_RGB if name == "nutsedge" else None)
                    for i, name in enumerate(self.class_names)
                ]
            ),
            static=True,
        )
        rec.log(PATH_WORLD, rr.ViewCoordinates.FRD, static=True)
        rec.log(PATH_FIELD, rr.ViewCoordinates.FRD, static=True)
        if self._link_state is not None:
            rec.log(PATH_LINK, rr.TextLog(f"link {self._link_state}", level="INFO"))
        if self._field_map is not None:
            self._log_field_map(rec, self._field_map)
        cam = self._camera
        if cam is None:
            return
        k, resolution_wh = self._logged_pinhole(cam)
        rot = np.asarray(cam.rotation_cart_from_cam, np.float64)
        pos = np.asarray(cam.camera_position_cart_m, np.float64).reshape(3)
        height_m = float(cam.ground_z_cart_m - pos[2])
        rec.log(PATH_CAMERA_3D, rr.Transform3D(translation=pos, mat3x3=rot), static=True)
        rec.log(
            PATH_CAMERA_3D,
            rr.Pinhole(
                image_from_camera=k,
                resolution=list(resolution_wh),
                camera_xyz=rr.ViewCoordinates.RDF,
                image_plane_distance=height_m if height_m > 0 else None,
            ),
            static=True,
        )
        if cam.footprint_cart_m is not None and len(cam.footprint_cart_m) >= 3:
            xy = np.asarray(cam.footprint_cart_m, np.float64).reshape(-1, 2)
            ring = np.column_stack([xy, np.full(len(xy), cam.ground_z_cart_m)])
            strip = rr.LineStrips3D([np.vstack([ring, ring[:1]])])
            rec.log(PATH_FOOTPRINT, strip, static=True)
            rec.log(f"{PATH_FIELD_CART}/footprint", strip, static=True)

    def _logged_pinhole(self, cam: RecordedCamera) -> tuple[FloatArray, tuple[int, int]]:
        """K [3, 3] and resolution (w, h) of the image as logged (frame × ``image_scale``, the
        size ``cv2.resize`` gives it), so the pinhole and camera/image agree."""
        s = self.image_scale
        w, h = cam.image_size_wh
        size = (max(1, round(w * s)), max(1, round(h * s)))
        k = np.asarray(cam.camera_matrix_px, np.float64).copy()
        k[0, :] *= size[0] / w
        k[1, :] *= size[1] / h
        return k, size

    def _ground_z_m(self) -> float:
        return self._camera.ground_z_cart_m if self._camera is not None else 0.0

    def _log_field_map(self, rec: rr.RecordingStream, fm: _FieldMap) -> None:
        import rerun as rr

        z = self._ground_z_m()
        (x0, x1), (y0, y1) = fm.x_range_m, fm.y_range_m
        outline = np.array([[x0, y0, z], [x1, y0, z], [x1, y1, z], [x0, y1, z], [x0, y0, z]])
        rec.log(f"{PATH_FIELD}/strip", rr.LineStrips3D([outline], colors=[[120, 120, 120]]), static=True)
        xyz = np.column_stack([fm.plants_xy_m, np.full(len(fm.plants_xy_m), z)])
        rec.log(
            PATH_FIELD_PLANTS,
            rr.Points3D(xyz, radii=0.01, colors=[[255, 255, 255]], labels=None),
            static=True,
        )

    def _log_sprays(self, rec: rr.RecordingStream, sp: _Sprays) -> None:
        import rerun as rr

        r = sp.rects_m
        z = self._ground_z_m()
        centres = np.column_stack([(r[:, 0] + r[:, 1]) / 2, (r[:, 2] + r[:, 3]) / 2, np.full(len(r), z)])
        half = np.column_stack([(r[:, 1] - r[:, 0]) / 2, (r[:, 3] - r[:, 2]) / 2, np.full(len(r), 0.001)])
        rec.log(
            PATH_FIELD_SPRAYS,
            rr.Boxes3D(centers=centres, half_sizes=half, colors=[[0, 150, 255]], fill_mode="solid"),
        )

    def _log_text(self, rec: rr.RecordingStream, t: _Text) -> None:
        import rerun as rr

        rec.set_time(TIMELINE_CAPTURE, timestamp=np.datetime64(t.wall_ns, "ns"))
        rec.log(PATH_LOG, rr.TextLog(t.message, level=t.level))

    def _log_frame(self, rec: rr.RecordingStream, f: _Frame) -> None:
        import rerun as rr

        s = self.image_scale
        tracks = None if f.track_ids is None else np.asarray(f.track_ids, np.int64).reshape(-1)
        rec.set_time(TIMELINE_FRAME, sequence=f.frame_index)
        rec.set_time(TIMELINE_CAPTURE, timestamp=np.datetime64(f.capture_wall_ns, "ns"))
        if f.image_rgb is not None and f.frame_index % self.image_every_n == 0:
            img: npt.NDArray[Any] = np.asarray(f.image_rgb)
            if s != 1.0:
                h, w = img.shape[:2]
                size = (max(1, round(w * s)), max(1, round(h * s)))
                img = cv2.resize(img, size, interpolation=cv2.INTER_AREA)
            if self.jpeg_quality is None:
                rec.log(PATH_IMAGE, rr.Image(img, color_model="L" if img.ndim == 2 else "RGB"))
            else:
                rec.log(
                    PATH_IMAGE,
                    rr.EncodedImage(contents=encode_jpeg(img, self.jpeg_quality), media_type="image/jpeg"),
                )
        if f.boxes_xyxy_px is not None:
            boxes = np.asarray(f.boxes_xyxy_px, np.float64).reshape(-1, 4) * s
            n = len(boxes)
            scores = np.asarray(f.scores if f.scores is not None else np.full(n, math.nan), np.float64)
            cls = np.asarray(f.class_ids if f.class_ids is not None else np.zeros(n), np.int64).reshape(-1)
            labels = [
                f"{self.class_names[c] if 0 <= c < len(self.class_names) else c} {sc:.2f}"
                for c, sc in zip(cls.tolist(), scores.reshape(-1).tolist(), strict=True)
            ]
            if tracks is not None and len(tracks) == n:
                labels = [
                    f"{lab.rsplit(' ', 1)[0]} #{t} {lab.rsplit(' ', 1)[1]}" if t >= 0 else lab
                    for lab, t in zip(labels, tracks.tolist(), strict=True)
                ]
            rec.log(
                PATH_DETECTIONS,
                rr.Boxes2D(
                    array=boxes,
                    array_format=rr.Box2DFormat.XYXY,
                    labels=labels,
                    class_ids=cls,
                    colors=_owner_colours(np.arange(n), tracks),
                ),
            )
        if f.masks is not None:
            outlines, owner = mask_outlines_px(f.masks, s)
            rec.log(PATH_MASKS, rr.LineStrips2D(outlines, colors=_owner_colours(owner, tracks), radii=0.6))
        if f.skeletons_px is not None:
            strips, plant = skeleton_strips_px(f.skeletons_px, s)
            rec.log(PATH_SKELETONS, rr.LineStrips2D(strips, colors=_owner_colours(plant, tracks), radii=1.0))
        if f.centres_px is not None:
            uv = scale_uv_px(f.centres_px, s)
            colours = _owner_colours(np.arange(len(uv)), tracks)
            rec.log(PATH_CENTRES, rr.Points2D(uv, radii=3.0, colors=colours))
        if f.cart_odom_m is not None:
            rec.log(PATH_FIELD_CART, rr.Transform3D(translation=[float(f.cart_odom_m), 0.0, 0.0]))
        if f.targets_cart_m is not None:
            self._log_targets(rec, f)
        for stage, ms in (f.latency_ms or {}).items():
            rec.log(f"{PATH_LATENCY}/{stage}", rr.Scalars(float(ms)))
        if f.fps is not None:
            rec.log(PATH_FPS, rr.Scalars(float(f.fps)))
        for reason, count in (f.drops or {}).items():
            rec.log(f"{PATH_DROPS}/{reason}", rr.Scalars(float(count)))
        with self._lock:
            dropped = sum(self._counts.dropped.values())
            errors = self._counts.errors
        rec.log(f"{PATH_RECORDER}/frames_dropped", rr.Scalars(float(dropped)))
        rec.log(f"{PATH_RECORDER}/errors", rr.Scalars(float(errors)))
        if f.link_state is not None and f.link_state != self._link_state:
            self._link_state = f.link_state
            level = "INFO" if f.link_state in ("up", "healthy", "ok") else "WARN"
            rec.log(PATH_LINK, rr.TextLog(f"link {f.link_state}", level=level))

    def _log_targets(self, rec: rr.RecordingStream, f: _Frame) -> None:
        import rerun as rr

        xy = np.asarray(f.targets_cart_m, np.float64).reshape(-1, 2)
        m = len(xy)
        ground_z = self._ground_z_m()
        xyz = np.column_stack([xy, np.full(m, ground_z)])
        radii = np.broadcast_to(
            np.asarray(f.target_radius_m if f.target_radius_m is not None else 0.02, np.float64), (m,)
        )
        ids = [] if f.target_ids is None else [int(i) for i in np.asarray(f.target_ids).reshape(-1)]
        have_ids = len(ids) == m
        labels = [f"#{i}" for i in ids] if have_ids else None
        colours = plant_colours(ids) if have_ids else plant_colours(np.arange(m))
        rec.log(PATH_TARGETS, rr.Points3D(xyz, radii=radii, labels=labels, colors=colours))
        if f.cart_odom_m is None or not have_ids:
            return
        # On the map: the newest MAP_TARGETS targets sent stay drawn where each was sent, on one
        # entity (an entity per target grew the SDK for every target of the shift).
        for k, tid in enumerate(ids):
            self._map_targets.add(tid, (xyz[k, 0] + float(f.cart_odom_m), xyz[k, 1], ground_z), radii[k])
        held = self._map_targets.ids()
        rec.log(
            PATH_FIELD_TARGETS,
            rr.Points3D(
                self._map_targets.xyz_m(),
                radii=self._map_targets.radii_m(),
                labels=[f"#{i}" for i in held],
                colors=plant_colours(held),
            ),
        )


class RecorderLogHandler(logging.Handler):
    """Forward log records to a ``Recorder``'s ``log`` entity (non-blocking, like every Recorder call)."""

    def __init__(self, recorder: Recorder, *, level: int = logging.INFO) -> None:
        super().__init__(level=level)
        self.recorder = recorder

    def emit(self, record: logging.LogRecord) -> None:
        if record.name.startswith(__name__):  # the recorder's own warnings would loop back
            return
        try:
            self.recorder.log_text(record.levelname, f"{record.name}: {record.getMessage()}")
        except Exception:
            self.handleError(record)
