"""The viewer's layout (``default_blueprint``) and how each ``.rrd`` file gets it without a new
blueprint stream per file (``BlueprintPerFile``, over the SDK internals of ``edge.rerun_compat``)."""

from __future__ import annotations

import logging
from pathlib import Path
from typing import TYPE_CHECKING, Any

from edge.recording.entities import (
    PATH_CAMERA_3D,
    PATH_DROPS,
    PATH_FIELD,
    PATH_FPS,
    PATH_LATENCY,
    PATH_LINK,
    PATH_LOG,
    PATH_RECORDER,
    PATH_WORLD,
    TIMELINE_FRAME,
)

if TYPE_CHECKING:
    import rerun as rr
    import rerun.blueprint as rrb

LOG = logging.getLogger("edge.recording")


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


class BlueprintPerFile:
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
