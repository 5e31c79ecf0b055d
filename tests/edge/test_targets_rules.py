"""The target rules the loop applies between decoding and sending (edge.targets): the box-centre
fallback, which detections become sightings, and the drop rules in their order."""

import math

import numpy as np

from edge.targets import centre_near_edge, drop_reason, grounded_sightings, plant_centres_px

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


def test_a_centre_near_the_border_makes_a_cut_view_whatever_its_box() -> None:
    """A plant entering the frame found by a part of it whose box stops short of the border: its
    centre 30 px from the top edge is a cut view once the margin (73.5 px = 4 cm at 1838 px/m)
    is on, and a whole one with the margin off; a centred plant is whole either way."""
    assert centre_near_edge((600.0, 30.0), (1200, 800), 73.5)
    assert centre_near_edge((1170.0, 400.0), (1200, 800), 73.5)  # right border: 29 px
    assert not centre_near_edge((600.0, 400.0), (1200, 800), 73.5)
    assert not centre_near_edge((600.0, 30.0), (1200, 800), 0.0)
    kw = {
        "ground_cart_m": np.array([[0.5, 0.1], [0.3, 0.0]]),
        "centres_px": np.array([[600.0, 30.0], [600.0, 400.0]]),
        "confidences": [0.9, 0.9],
        "boxes_xyxy_px": [(540.0, 10.0, 660.0, 90.0), (550.0, 350.0, 650.0, 450.0)],
        "image_wh": (1200, 800),
        "radius_m": 0.03,
        "frame_index": 1,
        "t_capture_ns": 1,
    }
    _, off = grounded_sightings(**kw)
    _, on = grounded_sightings(**kw, cut_margin_px=73.5)
    assert [x.truncated for x in off] == [False, False]
    assert [x.truncated for x in on] == [True, False]


def test_drop_rules_apply_in_order() -> None:
    ok = {"x_cart_m": 0.4, "y_cart_m": 0.0, "confidence": 0.9, "age_ms": 50.0, "model_healthy": True}
    assert drop_reason(**ok, **RULES) == ""
    assert drop_reason(**{**ok, "model_healthy": False, "confidence": 0.1}, **RULES) == "model_unhealthy"
    assert drop_reason(**{**ok, "confidence": 0.1, "y_cart_m": 1.0}, **RULES) == "low_confidence"
    assert drop_reason(**{**ok, "y_cart_m": 0.31}, **RULES) == "out_of_reach"
    assert drop_reason(**{**ok, "x_cart_m": -0.2}, **RULES) == "out_of_reach"
    assert drop_reason(**{**ok, "age_ms": 250.0}, **RULES) == "stale_frame (250 ms > 200 ms)"


def test_a_plant_seen_at_a_low_score_is_sent_once_one_view_reaches_min_confidence() -> None:
    """Detections between the model's threshold and targets.min_confidence track a plant but send
    nothing; the first view at min_confidence sends it (the hysteresis the daemon's default sets)."""
    import onnx

    from edge.config import Config
    from edge.inference import SHIPPED_MODEL
    from edge.model_contract import parse_metadata
    from edge.targets import Associator, Sighting, drop_reason_for

    t = Config().targets
    meta = {p.key: p.value for p in onnx.load(str(SHIPPED_MODEL), load_external_data=False).metadata_props}
    assert t.min_confidence > parse_metadata(meta).score_threshold  # the band exists
    assoc = Associator.from_config(t, confirm_hits=1)

    def sent(x_m: float, conf: float, frame: int) -> bool:
        s = Sighting(
            x_cart_m=x_m, y_cart_m=0.0, confidence=conf, radius_m=0.03, frame_index=frame, t_capture_ns=0
        )
        (u,) = assoc.update([s], odometer_at_capture_m=0.1 * frame)
        x_cart_m, y_cart_m = u.track.cart_xy_m(0.1 * frame)
        reason = drop_reason_for(
            t,
            x_cart_m=x_cart_m,
            y_cart_m=y_cart_m,
            confidence=u.track.confidence,
            age_ms=0.0,
            model_healthy=True,
        )
        if u.send and not reason:
            u.track.mark_sent()
            return True
        assert not u.send or reason == "low_confidence"
        return False

    low = t.min_confidence - 0.1
    assert [sent(0.5, low, 0), sent(0.4, low, 1), sent(0.3, t.min_confidence, 2), sent(0.2, low, 3)] == [
        False,
        False,
        True,
        False,  # sent already, and it has not moved
    ]
    assert assoc.plants_seen == 1
