"""Entity paths and timelines of the recording, in one place so the blueprint, the daemon and the
tests agree (the tree is drawn in the package's docstring, ``edge.recording``)."""

from __future__ import annotations

PATH_IMAGE = "camera/image"
PATH_DETECTIONS = "camera/detections"
PATH_MASKS = "camera/masks"
PATH_SKELETONS = "camera/skeletons"
PATH_CENTRES = "camera/centres"
PATH_PEAKS = "camera/peaks"
"""The model's centre-map peaks: the plants it counts (a model with model.centre_map only)."""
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
