"""One-to-one pairing of human boxes B_h with model boxes B_o (the B_h ∩ B_o of III-C.2)."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

DEFAULT_MATCH_IOU = 0.3
"""Smallest box IoU for a human and a model box to be one plant. Lower than the detection
convention 0.5 because human boxes are imprecise (III-C); whether a pair is *consistent* is then
decided by r_IoU and C_s, not by the boxes."""


def box_iou_matrix(
    a_xyxy: npt.NDArray[np.floating], b_xyxy: npt.NDArray[np.floating]
) -> npt.NDArray[np.float64]:
    """IoU of every box pair, float64 [len(a), len(b)]; boxes (x0, y0, x1, y1) px."""
    a = np.asarray(a_xyxy, dtype=np.float64).reshape(-1, 4)
    b = np.asarray(b_xyxy, dtype=np.float64).reshape(-1, 4)
    if len(a) == 0 or len(b) == 0:
        return np.zeros((len(a), len(b)))
    iw = np.clip(np.minimum(a[:, None, 2], b[None, :, 2]) - np.maximum(a[:, None, 0], b[None, :, 0]), 0, None)
    ih = np.clip(np.minimum(a[:, None, 3], b[None, :, 3]) - np.maximum(a[:, None, 1], b[None, :, 1]), 0, None)
    inter = iw * ih
    area_a = np.clip(a[:, 2] - a[:, 0], 0, None) * np.clip(a[:, 3] - a[:, 1], 0, None)
    area_b = np.clip(b[:, 2] - b[:, 0], 0, None) * np.clip(b[:, 3] - b[:, 1], 0, None)
    union = area_a[:, None] + area_b[None, :] - inter
    return np.where(union > 0, inter / np.where(union > 0, union, 1.0), 0.0)


def match_boxes(
    boxes_h_xyxy: npt.NDArray[np.floating],
    boxes_o_xyxy: npt.NDArray[np.floating],
    scores_o: npt.NDArray[np.floating] | None = None,
    min_iou: float = DEFAULT_MATCH_IOU,
) -> list[tuple[int, int]]:
    """Greedy one-to-one matching by score (the COCO evaluation's rule), scipy-free.

    Model boxes in descending score (ties: input order) each take the still-free human box of
    highest IoU >= min_iou (ties: lowest index). Returns (human index, model index) pairs.
    """
    iou = box_iou_matrix(boxes_h_xyxy, boxes_o_xyxy)
    n_h, n_o = iou.shape
    if n_h == 0 or n_o == 0:
        return []
    scores = np.ones(n_o) if scores_o is None else np.asarray(scores_o, dtype=np.float64).reshape(-1)
    if len(scores) != n_o:
        raise ValueError(f"match_boxes: {n_o} model boxes but {len(scores)} scores")
    free = np.ones(n_h, dtype=bool)
    pairs = []
    for j in np.argsort(-scores, kind="stable"):
        cand = np.where(free & (iou[:, j] >= min_iou), iou[:, j], -1.0)
        i = int(np.argmax(cand))
        if cand[i] >= 0:
            free[i] = False
            pairs.append((i, int(j)))
    return sorted(pairs)
