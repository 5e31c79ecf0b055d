"""The target rules the loop applies between decoding and sending (edge.targets): the box-centre
fallback, which detections become sightings, and the drop rules in their order."""

import math

import numpy as np

from edge.targets import drop_reason, grounded_sightings, plant_centres_px

RULES = {"min_confidence": 0.5, "reach_y_m": (-0.3, 0.3), "min_x_m": -0.1, "latency_budget_ms": 200.0}


def test_a_plant_without_a_decoded_centre_takes_its_box_centre() -> None:
    c = plant_centres_px([(10.0, 20.0), None], [(0, 0, 40, 40), (100, 50, 120, 90)])
    assert c.tolist() == [[10.0, 20.0], [110.0, 70.0]]
    assert plant_centres_px([], []).shape == (0, 2)


def test_only_detections_on_the_ground_become_sightings() -> None:
    ground = np.array([[0.5, 0.1], [math.nan, math.nan], [0.7, -0.2]])
    idx, sightings = grounded_sightings(
        ground_cart_m=ground,
        centres_px=np.array([[600.0, 400.0], [5.0, 5.0], [2.0, 400.0]]),
        confidences=[0.9, 0.8, 0.7],
        boxes_xyxy_px=[(550, 350, 650, 450), (0, 0, 10, 10), (0, 350, 40, 450)],
        image_wh=(1200, 800),
        radius_m=0.03,
        frame_index=7,
        t_capture_ns=123,
    )
    assert idx == [0, 2]
    assert [(s.x_cart_m, s.confidence, s.truncated) for s in sightings] == [
        (0.5, 0.9, False),
        (0.7, 0.7, True),
    ]
    assert sightings[0].off_centre == 0.0 and sightings[1].frame_index == 7
    empty = grounded_sightings(
        ground_cart_m=np.zeros((0, 2)),
        centres_px=np.zeros((0, 2)),
        confidences=[],
        boxes_xyxy_px=[],
        image_wh=(1200, 800),
        radius_m=0.03,
        frame_index=0,
        t_capture_ns=0,
    )
    assert empty == ([], [])


def test_drop_rules_apply_in_order() -> None:
    ok = {"x_cart_m": 0.4, "y_cart_m": 0.0, "confidence": 0.9, "age_ms": 50.0, "model_healthy": True}
    assert drop_reason(**ok, **RULES) == ""
    assert drop_reason(**{**ok, "model_healthy": False, "confidence": 0.1}, **RULES) == "model_unhealthy"
    assert drop_reason(**{**ok, "confidence": 0.1, "y_cart_m": 1.0}, **RULES) == "low_confidence"
    assert drop_reason(**{**ok, "y_cart_m": 0.31}, **RULES) == "out_of_reach"
    assert drop_reason(**{**ok, "x_cart_m": -0.2}, **RULES) == "out_of_reach"
    assert drop_reason(**{**ok, "age_ms": 250.0}, **RULES) == "stale_frame (250 ms > 200 ms)"
