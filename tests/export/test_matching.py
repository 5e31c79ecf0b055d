"""The parity comparison itself: one-to-one matching, tolerances, boundary ties, empty input."""

from __future__ import annotations

import numpy as np

from export.parity import BOX_ATOL_PX, SCORE_ATOL, box_iou_np, compare_outputs, match_greedy


def _out(boxes: list[list[float]], scores: list[float], masks: float = 0.5) -> dict[str, np.ndarray]:
    n = len(scores)
    return {
        "boxes": np.array(boxes, np.float32).reshape(-1, 4),
        "scores": np.array(scores, np.float32),
        "labels": np.ones(n, np.int64),
        "mask_probs": np.full((n, 1, 4, 4), masks, np.float32),
    }


def test_iou_of_empty_and_identical_boxes() -> None:
    assert box_iou_np(np.zeros((0, 4), np.float32), np.zeros((3, 4), np.float32)).shape == (0, 3)
    b = np.array([[0, 0, 10, 10], [5, 5, 15, 15]], np.float32)
    iou = box_iou_np(b, b)
    np.testing.assert_allclose(np.diag(iou), 1.0)
    assert iou[0, 1] == 25 / 175


def test_matching_is_one_to_one_and_order_free() -> None:
    a = np.array([[0, 0, 10, 10], [20, 20, 30, 30]], np.float32)
    b = a[::-1].copy()
    pairs = match_greedy(a, np.array([0.9, 0.8], np.float32), np.ones(2, np.int64), b, np.ones(2, np.int64))
    assert sorted(pairs) == [(0, 1), (1, 0)]
    other_label = match_greedy(
        a, np.array([0.9, 0.8], np.float32), np.ones(2, np.int64), b, np.zeros(2, np.int64)
    )
    assert other_label == []


def test_equal_outputs_pass_and_small_shifts_fail() -> None:
    ref = _out([[0, 0, 10, 10], [20, 20, 40, 40]], [0.9, 0.7])
    assert compare_outputs("same", ref, ref, score_thresh=0.05).ok
    empty = _out([], [])
    assert compare_outputs("empty", empty, empty, score_thresh=0.05).ok
    moved = _out([[0, 0, 10, 10 + 3 * BOX_ATOL_PX], [20, 20, 40, 40]], [0.9, 0.7])
    assert "box differs" in compare_outputs("moved", ref, moved, score_thresh=0.05).failures[0]
    rescored = _out([[0, 0, 10, 10], [20, 20, 40, 40]], [0.9, 0.7 + 3 * SCORE_ATOL])
    assert "score differs" in compare_outputs("rescored", ref, rescored, score_thresh=0.05).failures[0]
    remasked = _out([[0, 0, 10, 10], [20, 20, 40, 40]], [0.9, 0.7], masks=0.51)
    assert "mask probability" in compare_outputs("remasked", ref, remasked, score_thresh=0.05).failures[0]


def test_a_missing_detection_fails_unless_it_sat_on_the_boundary() -> None:
    ref = _out([[0, 0, 10, 10], [20, 20, 40, 40], [50, 50, 60, 60]], [0.9, 0.7, 0.3])
    lost = _out([[0, 0, 10, 10], [50, 50, 60, 60]], [0.9, 0.3])
    r = compare_outputs("lost", ref, lost, score_thresh=0.05)
    assert not r.ok and "no match" in r.failures[0]
    # Top-k near-tie: the last kept detection differs, both scores equal within SCORE_ATOL.
    a = _out([[0, 0, 10, 10], [20, 20, 40, 40]], [0.9, 0.5])
    b = _out([[0, 0, 10, 10], [70, 70, 80, 80]], [0.9, 0.5 + SCORE_ATOL / 2])
    swapped = compare_outputs("tie", a, b, score_thresh=0.05)
    assert swapped.ok and swapped.boundary_swaps == 2
    # At the score threshold: present on one side only, score within SCORE_ATOL of it.
    c = _out([[0, 0, 10, 10], [20, 20, 40, 40]], [0.9, 0.05 + SCORE_ATOL / 2])
    assert compare_outputs("thresh", c, _out([[0, 0, 10, 10]], [0.9]), score_thresh=0.05).ok
