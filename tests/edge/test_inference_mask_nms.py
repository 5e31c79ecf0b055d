"""The edge's mask-aware duplicate removal (edge/inference.py ``mask_nms``): the same instances
as drawing both masks on one canvas, computed only where two boxes overlap."""

from __future__ import annotations

import numpy as np
from helpers.instances import blob

from edge.inference import Instance, mask_nms


def _instance(rng: np.random.Generator, score: float, box: tuple[int, int, int, int]) -> Instance:
    x0, y0, w, h = box
    prob = rng.random((h, w)).astype(np.float32)
    return Instance(box_xyxy_px=(x0, y0, x0 + w, y0 + h), score=score, prob_box=prob, offset_uv_px=(x0, y0))


def _reference(instances: list[Instance], iou_thresh: float, prob_thresh: float) -> list[int]:
    """Every mask drawn on a whole frame canvas, IoU counted there: indices kept, in input order."""
    canvases = []
    for inst in instances:
        c = np.zeros((400, 600), bool)
        u, v = inst.offset_uv_px
        h, w = inst.prob_box.shape
        c[v : v + h, u : u + w] = inst.prob_box > prob_thresh
        canvases.append(c)
    kept: list[int] = []
    for k in sorted(range(len(instances)), key=lambda k: -instances[k].score):
        ious = []
        for j in kept:
            union = np.count_nonzero(canvases[k] | canvases[j])
            ious.append(np.count_nonzero(canvases[k] & canvases[j]) / union if union else 0.0)
        if not any(iou > iou_thresh for iou in ious):
            kept.append(k)
    return sorted(kept)


def test_a_copy_of_a_plant_is_dropped_and_its_overlapping_neighbour_kept() -> None:
    plant = blob(0.9, (100, 100, 80, 60))
    copy = blob(0.6, (103, 102, 80, 60))
    neighbour = blob(0.7, (150, 120, 80, 60))  # its box overlaps the plant's, its mask little
    far = blob(0.5, (400, 300, 50, 50))
    kept = mask_nms([plant, copy, neighbour, far], iou_thresh=0.5, prob_thresh=0.5)
    assert [id(i) for i in kept] == [id(plant), id(neighbour), id(far)]


def test_it_keeps_what_a_whole_canvas_comparison_keeps() -> None:
    rng = np.random.default_rng(1)
    for trial in range(40):
        n = int(rng.integers(1, 9))
        instances = []
        for _ in range(n):
            w, h = int(rng.integers(1, 120)), int(rng.integers(1, 120))
            x0, y0 = int(rng.integers(0, 600 - w)), int(rng.integers(0, 400 - h))
            inst = _instance(rng, float(rng.random()), (x0, y0, w, h))
            if rng.random() < 0.3:  # sparse or empty masks too
                inst.prob_box[rng.random(inst.prob_box.shape) < 0.8] = 0.0
            instances.append(inst)
        if n > 1 and trial % 2 == 0:  # a shifted duplicate of one of them
            src = instances[0]
            u, v = src.offset_uv_px
            instances.append(
                Instance(
                    box_xyxy_px=src.box_xyxy_px,
                    score=float(rng.random()),
                    prob_box=src.prob_box[1:, 1:].copy(),
                    offset_uv_px=(u + 1, v + 1),
                )
            )
        for iou_thresh in (0.1, 0.5):
            got = mask_nms(instances, iou_thresh=iou_thresh, prob_thresh=0.5)
            want = [instances[k] for k in _reference(instances, iou_thresh, 0.5)]
            assert [id(i) for i in got] == [id(i) for i in want], f"trial {trial}, IoU threshold {iou_thresh}"
