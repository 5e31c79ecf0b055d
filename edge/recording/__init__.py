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
    camera/peaks        Points2D: the centre map's peaks, the plants the model counts (a model
                        with a centre map only; they keep crowded plants in duplicate removal)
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

Modules, one job each: ``spec`` (the flag), ``entities`` (paths and timelines), ``overlays`` (pure
conversions, colours, the map's targets), ``packets`` (what the loop hands over: a frame's
``Detections``, ``TargetMarks`` and ``LoopStatus``; the status), ``storage`` (the disk budget),
``blueprint`` (the layout, one blueprint stream for all files), ``recorder`` (the caller's side),
``writer`` (the worker thread), ``draw`` (packets -> entities); the SDK's private internals are in
``edge.rerun_compat``.
"""

from __future__ import annotations

from edge.recording.blueprint import (
    BlueprintPerFile,
    default_blueprint,
)
from edge.recording.entities import (
    MAP_TARGETS,
    PATH_CAMERA_3D,
    PATH_CENTRES,
    PATH_DETECTIONS,
    PATH_DROPS,
    PATH_FIELD,
    PATH_FIELD_CART,
    PATH_FIELD_PLANTS,
    PATH_FIELD_SPRAYS,
    PATH_FIELD_TARGETS,
    PATH_FOOTPRINT,
    PATH_FPS,
    PATH_IMAGE,
    PATH_LATENCY,
    PATH_LINK,
    PATH_LOG,
    PATH_MASKS,
    PATH_PEAKS,
    PATH_RECORDER,
    PATH_SKELETONS,
    PATH_TARGETS,
    PATH_WORLD,
    TIMELINE_CAPTURE,
    TIMELINE_FRAME,
)
from edge.recording.overlays import (
    NUTSEDGE_RGB,
    FloatArray,
    MapTargets,
    MaskInput,
    encode_jpeg,
    mask_outlines_px,
    plant_colours,
    scale_uv_px,
    skeleton_strips_px,
)
from edge.recording.packets import (
    Detections,
    LoopStatus,
    RecordedCamera,
    RecorderStatus,
    TargetMarks,
)
from edge.recording.recorder import (
    Recorder,
    RecorderLogHandler,
)
from edge.recording.spec import (
    DEFAULT_CONNECT_URL,
    DEFAULT_PORT,
    DEFAULT_SERVE_HOST,
    SPEC_FORMS,
    RerunMode,
    RerunSpec,
    RerunSpecError,
    parse_rerun_spec,
    viewer_reachable,
)
from edge.recording.storage import (
    RESUME_MARGIN,
    storage_problem,
)

__all__ = [
    "DEFAULT_CONNECT_URL",
    "DEFAULT_PORT",
    "DEFAULT_SERVE_HOST",
    "MAP_TARGETS",
    "NUTSEDGE_RGB",
    "PATH_CAMERA_3D",
    "PATH_CENTRES",
    "PATH_DETECTIONS",
    "PATH_DROPS",
    "PATH_FIELD",
    "PATH_FIELD_CART",
    "PATH_FIELD_PLANTS",
    "PATH_FIELD_SPRAYS",
    "PATH_FIELD_TARGETS",
    "PATH_FOOTPRINT",
    "PATH_FPS",
    "PATH_IMAGE",
    "PATH_LATENCY",
    "PATH_LINK",
    "PATH_LOG",
    "PATH_MASKS",
    "PATH_PEAKS",
    "PATH_RECORDER",
    "PATH_SKELETONS",
    "PATH_TARGETS",
    "PATH_WORLD",
    "RESUME_MARGIN",
    "SPEC_FORMS",
    "TIMELINE_CAPTURE",
    "TIMELINE_FRAME",
    "BlueprintPerFile",
    "Detections",
    "FloatArray",
    "LoopStatus",
    "MapTargets",
    "MaskInput",
    "RecordedCamera",
    "Recorder",
    "RecorderLogHandler",
    "RecorderStatus",
    "RerunMode",
    "RerunSpec",
    "RerunSpecError",
    "TargetMarks",
    "default_blueprint",
    "encode_jpeg",
    "mask_outlines_px",
    "parse_rerun_spec",
    "plant_colours",
    "scale_uv_px",
    "skeleton_strips_px",
    "storage_problem",
    "viewer_reachable",
]
