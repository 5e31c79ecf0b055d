"""A recording read back with rerun-sdk's own reader (``rerun.chunk.RrdReader``), not only
``rerun rrd verify``: the entities a person finds in the viewer, one row per frame where the loop
logs every frame, and the Python log lines in the ``log`` entity (the daemon installs
``RecorderLogHandler``)."""

from __future__ import annotations

import logging
from collections import Counter
from pathlib import Path
from typing import Any

import pytest
from rerun.chunk import RrdReader

from edge.config import load_config
from edge.daemon import Daemon

FRAMES = 5
PER_FRAME = (
    "/camera/image",
    "/camera/detections",
    "/camera/masks",
    "/camera/skeletons",
    "/camera/centres",
    "/world/targets",
    "/metrics/fps",
    "/metrics/latency_ms/onnxruntime",
)


def read_back(path: Path) -> tuple[Counter[str], dict[str, dict[str, list[Any]]]]:
    """Rows per entity, and every component column's values per entity."""
    rows: Counter[str] = Counter()
    values: dict[str, dict[str, list[Any]]] = {}
    for chunk in RrdReader(path).stream():
        rows[chunk.entity_path] += chunk.num_rows
        batch = chunk.to_record_batch()
        cols = values.setdefault(chunk.entity_path, {})
        for name in batch.schema.names:
            if ":" in name:
                cols.setdefault(name, []).extend(batch.column(name).to_pylist())
    return rows, values


def test_a_run_reads_back_with_its_entities_and_log_lines(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    caplog.set_level(logging.INFO)  # what `nutsedge run` sets up (edge.logs.setup_logging)
    rrd = tmp_path / "rec.rrd"
    cfg = load_config(
        None,
        [
            f"run.max_frames={FRAMES}",
            "sim.realtime=false",
            f'rerun.spec="save:{rrd}"',
            "run.log_json=false",
        ],
    )
    summary = Daemon(config=cfg, run_dir=tmp_path / "run").run()
    assert summary["frames"] == FRAMES
    (path,) = (Path(p) for p in summary["recording"])
    rows, values = read_back(path)
    for entity in PER_FRAME:
        assert rows[entity] == FRAMES, (entity, rows[entity], sorted(rows))
    assert rows["/world"] >= 1 and "ViewCoordinates:xyz" in values["/world"]
    pinhole = values["/world/camera"]
    assert pinhole["Pinhole:resolution"][0] == [[float(cfg.camera.width_px), float(cfg.camera.height_px)]]
    assert "Transform3D:translation" in pinhole
    assert rows["/world/footprint"] == 1
    texts = [t for batch in values["/log"]["TextLog:text"] for t in batch]
    assert "nutsedge.daemon: started" in texts, texts
    assert any(t.startswith("edge.mavlink.link: autopilot found") for t in texts), texts
    assert values["/camera/image"]["EncodedImage:media_type"][0] == ["image/jpeg"]
    # A target's label (when one was sent in these frames) is its track id, as in the journal.
    labels = [lab for batch in values["/world/targets"].get("Points3D:labels", []) if batch for lab in batch]
    assert all(lab.startswith("#") and lab[1:].isdigit() for lab in labels), labels
