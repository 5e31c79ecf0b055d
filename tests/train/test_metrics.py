"""Metrics of III-C / IV (eq. (7)-(12), r_d, r_a, r_FP, r_FN) against hand-computed examples."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from helpers.synthetic_plants import plant_map, random_plant

from train.metrics import (
    EvalParams,
    HumanPlant,
    ModelPlant,
    TruePlant,
    aggregate,
    agreement_rates,
    density_counts,
    density_ratio,
    evaluate_image,
    image_row,
    match_boxes,
    mean_over_images,
    rasterise_segments,
    region_iou,
    size_weighted,
    skeleton_similarity,
)


def test_region_iou_by_hand() -> None:
    p_s = np.zeros((4, 4), np.float32)
    p_o = np.zeros((4, 4), np.float32)
    p_s[0, 0:4] = 0.9  # I_S: 4 pixels
    p_o[0, 2:4] = 0.8  # I_o: row 0 cols 2-3 and row 1 cols 0-3 -> 6 pixels, 2 shared
    p_o[1, :] = 0.6
    p_o[2, 0] = 0.5  # == t: not in I_o (eq. (7) is strict)
    assert region_iou(p_s, p_o, 0.5) == pytest.approx(2 / 8)
    assert math.isnan(region_iou(np.zeros((3, 3)), np.zeros((3, 3))))
    with pytest.raises(ValueError, match="shape"):
        region_iou(p_s, np.zeros((3, 3)))


def test_rasterise_and_skeleton_similarity_by_hand() -> None:
    s_h = np.array([[0.5, 0.5, 9.5, 0.5]], np.float32)  # pixels (0..9, 0): |S_h| = 10
    assert sorted(map(tuple, rasterise_segments(s_h))) == [(u, 0) for u in range(10)]
    s_o = np.array([[u, 2] for u in range(5)] + [[u, 6] for u in range(3)] + [[20, 0]])
    # 5 pixels 2 px off the line, 3 pixels 6 px off, 1 pixel 11 px beyond its end
    assert skeleton_similarity(s_o, s_h, 5.0) == pytest.approx(5 / 10)
    assert skeleton_similarity(s_o, s_h, 6.0) == pytest.approx(8 / 10)  # d itself counts (<=)
    mask = np.zeros((3, 10), bool)
    mask[0, :] = True
    assert skeleton_similarity(mask, s_h, 0.0) == pytest.approx(1.0)
    assert skeleton_similarity(mask, s_h, 0.0, s_o_offset_uv_px=(0, 1)) == pytest.approx(0.0)
    assert math.isnan(skeleton_similarity(s_o, np.zeros((0, 4)), 5.0))  # no S_h: undefined
    assert skeleton_similarity(np.zeros((0, 2)), s_h, 5.0) == 0.0  # no S_o: nothing found


def test_match_boxes_greedy_by_score() -> None:
    h = np.array([[0, 0, 10, 10], [20, 0, 30, 10], [100, 100, 110, 110]], float)
    o = np.array([[1, 0, 11, 10], [0, 0, 10, 10], [21, 0, 31, 10], [50, 50, 60, 60]], float)
    # o1 (score .9) takes h0 exactly; o0 (IoU .82 with h0) finds h0 taken; o2 takes h1.
    assert match_boxes(h, o, np.array([0.5, 0.9, 0.8, 0.7])) == [(0, 1), (1, 2)]
    assert match_boxes(h, np.zeros((0, 4))) == [] and match_boxes(np.zeros((0, 4)), o) == []


def test_size_weighted_literal_and_normalised() -> None:
    w = size_weighted(np.array([1.0, 0.5]), np.array([30, 10]))
    assert w.normalised == pytest.approx(0.75 + 0.125)
    assert w.literal == pytest.approx((0.75 + 0.125) / 2)
    empty = size_weighted(np.array([]), np.array([]))
    assert math.isnan(empty.normalised) and math.isnan(empty.literal) and empty.n_b == 0
    assert mean_over_images([0.5, math.nan, 1.0]) == (0.75, 2)
    assert math.isnan(mean_over_images([math.nan])[0])


def test_density_ratio_by_hand() -> None:
    mask = np.zeros((10, 10), bool)
    mask[0, :] = True  # c_s = 10, c_I = 100
    counts = density_counts(mask, np.array([[0, 0, 4, 5], [2, 0, 4, 5]]))  # union 4x5 = 20 px, 4 nutsedge
    assert (counts.c_a, counts.c_o, counts.c_s, counts.c_i) == (4, 20, 10, 100)
    assert density_ratio(counts) == pytest.approx((4 / 20) / (10 / 100))
    assert math.isnan(density_ratio(density_counts(mask, np.zeros((0, 4)))))  # no detections
    assert math.isnan(density_ratio(density_counts(np.zeros((5, 5), bool), np.array([[0, 0, 2, 2]]))))


def test_agreement_rates_by_hand() -> None:
    r = agreement_rates(n_consistent=8, n_o_fp=1, n_o_fn=1, n_h_fn=1)
    assert (r.n_d, r.r_a, r.r_fn, r.r_fp) == (10, 0.8, 0.1, pytest.approx(1 / 11))
    z = agreement_rates(n_consistent=0, n_o_fp=0, n_o_fn=0, n_h_fn=0)
    assert math.isnan(z.r_a) and math.isnan(z.r_fp) and math.isnan(z.r_fn)
    only_fp = agreement_rates(n_consistent=0, n_o_fp=2, n_o_fn=0, n_h_fn=0)
    assert only_fp.r_fp == 1.0 and math.isnan(only_fp.r_a)
    with pytest.raises(ValueError):
        agreement_rates(n_consistent=-1, n_o_fp=0, n_o_fn=0, n_h_fn=0)


def _scene() -> tuple[list[HumanPlant], list[ModelPlant], list[TruePlant]]:
    rng = np.random.default_rng(7)
    plants = [random_plant(rng, centre_px=(150.0 + 300 * k, 200.0), frame_hw=(400, 1000)) for k in range(3)]
    human = [
        HumanPlant(box_xyxy_px=tuple(map(float, p.box_xyxy_px)), skeleton_px=p.segments_px) for p in plants
    ]
    truth = [TruePlant(box_xyxy_px=tuple(map(float, p.box_xyxy_px)), centre_px=p.centre_px) for p in plants]
    model = [
        ModelPlant(
            box_xyxy_px=tuple(map(float, p.box_xyxy_px)),
            score=0.9,
            prob=plant_map(p),
            prob_offset_uv_px=p.box_xyxy_px[:2],
        )
        for p in plants[:2]
    ]
    fake = np.zeros((40, 40), np.float32)
    fake[18:22, :] = 0.9  # a bar where there is no plant
    model.append(
        ModelPlant(box_xyxy_px=(900.0, 20.0, 940.0, 60.0), score=0.5, prob=fake, prob_offset_uv_px=(900, 20))
    )
    return human, model, truth


def test_evaluate_image_with_truth_and_aggregate() -> None:
    human, model, truth = _scene()
    ev = evaluate_image(image_id=3, shape_hw=(400, 1000), human=human, model=model, truth=truth)
    matched = [r for r in ev.rows if r.human_index is not None and r.model_index is not None]
    assert len(matched) == 2 and all(r.consistent for r in matched)
    assert all(r.r_iou == pytest.approx(1.0) for r in matched)  # the model's map is the label's NSPM
    assert all(r.c_s >= 0.9 for r in matched)
    classes = sorted((c.sides, c.label_class, c.auto) for c in ev.cases)
    assert classes == [(("human",), "B_o_FN", True), (("model",), "B_o_FP", True)]
    sizes = np.array([r.skeleton_px for r in ev.rows if r.human_index is not None], float)
    expected = float((sizes[:2] * np.array([1.0, 1.0])).sum() / sizes.sum())  # plant 3 missed: r_IoU 0
    assert ev.s_iou.normalised == pytest.approx(expected)
    assert ev.s_iou.literal == pytest.approx(expected / 3)
    table = aggregate([ev], params=EvalParams())
    json.dumps(table, allow_nan=False)  # strict JSON
    assert (table["R_a"], table["R_c"], table["B_o_FN"], table["B_o_FP"]) == (2, 2, 1, 1)
    assert table["r_a"] == pytest.approx(2 / 3) and table["r_fn"] == pytest.approx(1 / 3)
    assert table["r_fp"] == pytest.approx(1 / 4) and table["n_t_S"] == 1
    assert table["r_d"] > 1.0
    row = image_row(ev)
    assert row["n_b"] == 3 and len(row["pairs"]) == 4


def test_unreviewed_cases_leave_rates_open() -> None:
    human, model, _ = _scene()
    ev = evaluate_image(image_id=1, shape_hw=(400, 1000), human=human, model=model)
    table = aggregate([ev])
    assert table["unclassified"] == 2 and table["r_a"] is None and table["r_fp"] is None


def test_degenerate_images() -> None:
    empty = evaluate_image(image_id=0, shape_hw=(50, 60), human=[], model=[])
    assert empty.rows == () and empty.cases == () and math.isnan(empty.s_iou.normalised)
    table = aggregate([empty])
    assert (
        table["n_t_S"] == 0 and table["r_iou_mean"] is None and table["r_a"] is None and table["r_d"] is None
    )
    human, model, truth = _scene()
    no_det = evaluate_image(image_id=1, shape_hw=(400, 1000), human=human, model=[], truth=truth)
    assert no_det.s_iou.normalised == 0.0 and {c.label_class for c in no_det.cases} == {"B_o_FN"}
    t = aggregate([no_det])
    assert t["r_fn"] == 1.0 and t["r_a"] == 0.0 and t["r_d"] is None
    no_lab = evaluate_image(image_id=2, shape_hw=(400, 1000), human=[], model=model[:2], truth=truth)
    assert math.isnan(no_lab.s_iou.normalised) and {c.label_class for c in no_lab.cases} == {"B_h_FN"}
    assert aggregate([no_lab])["r_a"] == 0.0
