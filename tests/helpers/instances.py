"""Detections for tests of the edge's duplicate removal (edge/inference.py ``mask_nms``)."""

from __future__ import annotations

import numpy as np

from edge.inference import Instance


def blob(score: float, box: tuple[int, int, int, int]) -> Instance:
    """A plant-like solid ellipse filling its box ``(x0, y0, w, h)`` frame px."""
    x0, y0, w, h = box
    yy, xx = np.mgrid[0:h, 0:w]
    prob = ((((xx + 0.5) / w - 0.5) ** 2 + ((yy + 0.5) / h - 0.5) ** 2) < 0.25).astype(np.float32)
    return Instance(box_xyxy_px=(x0, y0, x0 + w, y0 + h), score=score, prob_box=prob, offset_uv_px=(x0, y0))
