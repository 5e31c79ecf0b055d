"""A recording read back with rerun-sdk's own reader (``rerun.chunk.RrdReader``), not only
``rerun rrd verify``: the entities a person finds in the viewer, one row per frame where the loop
logs every frame, and the Python log lines in the ``log`` entity (the daemon installs
``RecorderLogHandler``)."""

from __future__ import annotations

import json
import logging
from collections import Counter
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from rerun.chunk import RrdReader

from edge.config import load_config
from edge.daemon import Daemon

FRAMES = 48  # the demo field's first plant is detected from frame 12-17 or later (the camera's noise varies; 1 m/s, 30 fps)
PER_FRAME = (
    "/camera/image",
    "/camera/detections",
    "/camera/masks",
    "/camera/skeletons",
    "/camera/centres",
    "/camera/peaks",  # the shipped model has a centre map
    "/world/targets",
    "/metrics/fps",
    "/metrics/latency_ms/onnxruntime",
    "/field/cart",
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


@pytest.mark.parametrize("centre_source", ["mean", "model"])
def test_a_run_reads_back_with_its_entities_and_log_lines(
    tmp_path: Path, caplog: pytest.LogCaptureFixture, centre_source: str
) -> None:
    """With centre_source "mean" the skeletons are decoded before the send; with "model" (the
    centre head alone) on the recorder's thread, when it draws the frame: the recording is the
    same either way."""
    caplog.set_level(logging.INFO)  # what `nutsedge run` sets up (edge.logs.setup_logging)
    rrd = tmp_path / "rec.rrd"
    cfg = load_config(
        None,
        [
            f"run.max_frames={FRAMES}",
            "sim.realtime=false",
            f'rerun.spec="save:{rrd}"',
            "run.log_json=false",
            f'model.centre_source="{centre_source}"',
        ],
    )
    summary = Daemon(config=cfg, run_dir=tmp_path / "run").run()
    assert summary["frames"] == FRAMES
    (path,) = (Path(p) for p in summary["recording"])
    rows, values = read_back(path)
    for entity in PER_FRAME:
        assert rows[entity] == FRAMES, (entity, rows[entity], sorted(rows))
    assert rows["/world"] >= 1 and "ViewCoordinates:xyz" in values["/world"]
    # The image is a child of the pinhole, and the pinhole has the logged image's resolution, so
    # the 3D view draws the image in the frustum and 2D and 3D are linked.
    pinhole = values["/camera"]
    logged_wh = [
        round(cfg.camera.width_px * cfg.rerun.image_scale),
        round(cfg.camera.height_px * cfg.rerun.image_scale),
    ]
    assert pinhole["Pinhole:resolution"][0] == [[float(v) for v in logged_wh]]
    assert "Transform3D:translation" in pinhole
    jpeg = values["/camera/image"]["EncodedImage:blob"][0][0]
    decoded = cv2.imdecode(np.frombuffer(bytes(jpeg), np.uint8), cv2.IMREAD_COLOR)
    assert [decoded.shape[1], decoded.shape[0]] == logged_wh
    # Class ids and their names: an annotation context at the root, class ids on every box.
    context = values["/"]["AnnotationContext:context"][0][0]
    assert any(c["class_description"]["info"]["label"] == "nutsedge" for c in context), context
    assert values["/camera/detections"]["Boxes2D:class_ids"]
    # One colour per track, the same in every frame: box colour and "#id" label agree across frames.
    colour_of: dict[str, set[int]] = {}
    for labels, colours in zip(
        values["/camera/detections"]["Boxes2D:labels"],
        values["/camera/detections"]["Boxes2D:colors"],
        strict=True,
    ):
        for label, colour in zip(labels or [], colours or [], strict=True):
            if "#" in label:
                colour_of.setdefault(label.split()[1], set()).add(colour)
    assert colour_of, "no detection carried its track id"
    assert all(len(c) == 1 for c in colour_of.values()), colour_of
    assert any(
        len([1 for lab in ls or [] if "#" in lab]) for ls in values["/camera/detections"]["Boxes2D:labels"]
    )
    # The map: the cart's pose per frame, the field's plants, and on one entity every target sent
    # (fewer than MAP_TARGETS here), labelled with its id.
    journal_ids = {
        int(json.loads(line)["target_id"])
        for line in (tmp_path / "run" / "targets.jsonl").read_text().splitlines()
        if json.loads(line)["event"] == "sent"
    }
    assert not [e for e in rows if e.startswith("/field/targets/")], "an entity per target again"
    map_ids = {int(lab[1:]) for batch in values["/field/targets"]["Points3D:labels"] for lab in batch}
    assert map_ids == journal_ids
    xs = [t[0][0] for t in values["/field/cart"]["Transform3D:translation"]]
    assert xs == sorted(xs) and xs[-1] > xs[0], xs  # the cart drives forward along the strip
    assert rows["/field/plants"] == 1 and len(values["/field/plants"]["Points3D:positions"][0]) > 0
    if summary.get("spray_score", {}).get("hit"):
        assert rows["/field/sprays"] == 1
    assert rows["/world/footprint"] == 1
    # Decoded before or after the send, the skeletons are drawn.
    assert any(values["/camera/skeletons"]["LineStrips2D:strips"]), "no skeleton drawn"
    texts = [t for batch in values["/log"]["TextLog:text"] for t in batch]
    assert "nutsedge.daemon: started" in texts, texts
    assert any(t.startswith("edge.mavlink.link: autopilot found") for t in texts), texts
    assert values["/camera/image"]["EncodedImage:media_type"][0] == ["image/jpeg"]
    # A target's label (when one was sent in these frames) is its track id, as in the journal.
    labels = [lab for batch in values["/world/targets"].get("Points3D:labels", []) if batch for lab in batch]
    assert all(lab.startswith("#") and lab[1:].isdigit() for lab in labels), labels
