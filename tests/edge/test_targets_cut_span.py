"""A plant seen only cut by the view's near or far edge (edge.targets.cut_span): its target covers
the span between the estimate and the edge, until a whole view places it."""

import numpy as np
import pytest

from edge.targets import (
    Associator,
    Sighting,
    across_track_borders,
    border_mids_px,
    cut_edge_px,
    cut_span,
    grounded_sightings,
)

WH = (1200, 800)


def _sighting(x_m: float, *, edge_x_m: float | None, truncated: bool, frame: int = 0) -> Sighting:
    return Sighting(
        x_cart_m=x_m,
        y_cart_m=0.1,
        confidence=0.99,
        radius_m=0.03,
        frame_index=frame,
        t_capture_ns=frame,
        truncated=truncated,
        off_centre=0.2,
        cut_edge_x_cart_m=edge_x_m,
    )


def test_the_span_runs_halfway_to_the_edge_and_is_capped() -> None:
    assert cut_span(0.20, [0.10], 0.05) == pytest.approx((-0.05, 0.05))  # half of 10 cm, at the cap
    assert cut_span(0.20, [0.16], 0.05) == pytest.approx((-0.02, 0.02))
    assert cut_span(0.40, [0.52], 0.05) == pytest.approx((0.05, 0.05))  # towards the far edge, capped
    assert cut_span(0.20, [0.10, 0.14, 0.30], 0.1) == pytest.approx((-0.03, 0.03))  # the median edge
    assert cut_span(0.20, [0.10], 0.0) == (0.0, 0.0)  # off
    assert cut_span(0.20, [], 0.05) == (0.0, 0.0)


def test_the_borders_across_the_track_follow_the_camera_not_the_image() -> None:
    """The nominal camera (image rows along the track): top and bottom; one turned a quarter
    (image columns along the track): left and right."""
    mids_px = border_mids_px(WH)
    assert mids_px.tolist() == [[0, 399.5], [599.5, 0], [1199, 399.5], [599.5, 799]]
    # ground of (left, top, right, bottom) midpoints, cart m; the image centre at (0.3, 0)
    rows_along = np.array([[0.3, -0.326], [0.518, 0.0], [0.3, 0.326], [0.082, 0.0]])
    cols_along = np.array([[0.082, 0.0], [0.3, 0.22], [0.518, 0.0], [0.3, -0.22]])
    centre = np.array([0.3, 0.0])
    assert across_track_borders(rows_along, centre) == {"top", "bottom"}
    assert across_track_borders(cols_along, centre) == {"left", "right"}
    missing = rows_along.copy()
    missing[1] = np.nan  # the far edge's ray misses the ground
    assert across_track_borders(missing, centre) == {"bottom"}


def test_a_box_meets_an_across_border_at_its_sides_midpoint() -> None:
    across = {"top", "bottom"}
    assert cut_edge_px((500.0, 700.0, 700.0, 799.0), WH, across) == (600.0, 799.0)
    assert cut_edge_px((500.0, 0.0, 700.0, 90.0), WH, across) == (600.0, 0.0)
    assert cut_edge_px((0.0, 300.0, 90.0, 500.0), WH, across) is None  # cut at a side: along the track
    assert cut_edge_px((500.0, 300.0, 700.0, 500.0), WH, across) is None  # whole
    assert cut_edge_px((500.0, 0.0, 700.0, 799.0), WH, across) is None  # longer than the view


def test_grounded_sightings_carry_the_edge_where_the_box_meets_one() -> None:
    _, s = grounded_sightings(
        ground_cart_m=np.array([[0.12, 0.1], [0.3, 0.0]]),
        centres_px=np.array([[600.0, 730.0], [600.0, 400.0]]),
        confidences=[0.9, 0.9],
        boxes_xyxy_px=[(540.0, 660.0, 660.0, 799.0), (550.0, 350.0, 650.0, 450.0)],
        image_wh=WH,
        radius_m=0.03,
        frame_index=1,
        t_capture_ns=1,
        cut_edges_cart_m=np.array([[0.082, 0.1], [np.nan, np.nan]]),
    )
    assert [x.cut_edge_x_cart_m for x in s] == [0.082, None]
    assert [x.truncated for x in s] == [True, False]


def test_a_track_seen_only_cut_sends_the_span_until_a_whole_view_places_it() -> None:
    """A plant at the back of the first frame (cut by the near edge, 8 cm behind its estimate):
    its target is centred 4 cm nearer the edge and 4 cm wider. Without the setting it sits at
    the estimate. A track that later gets a whole view sends that view's estimate, 3 cm wide."""
    on = Associator(radius_m=0.04, cut_span_max_m=0.05)
    off = Associator(radius_m=0.04)
    for assoc, shift, radius in ((on, -0.04, 0.07), (off, 0.0, 0.03)):
        (u,) = assoc.update([_sighting(0.20, edge_x_m=0.12, truncated=True)], 0.0)
        assert u.send
        assert u.track.target_cart_xy_m(0.0) == pytest.approx((0.20 + shift, 0.1))
        assert u.track.target_radius_m == pytest.approx(radius)
        assert u.track.cart_xy_m(0.0) == pytest.approx((0.20, 0.1))  # the estimate itself is kept
    # cut at the far edge first, then whole: the whole view rules
    later = Associator(radius_m=0.04, cut_span_max_m=0.05)
    (u1,) = later.update([_sighting(0.45, edge_x_m=0.52, truncated=True)], 0.0)
    assert u1.track.target_cart_xy_m(0.0)[0] == pytest.approx(0.485)
    (u2,) = later.update([_sighting(0.35, edge_x_m=None, truncated=False, frame=1)], 0.1)
    assert u2.track is u1.track
    assert u2.track.target_cart_xy_m(0.1) == pytest.approx((0.35, 0.1))
    assert u2.track.target_radius_m == pytest.approx(0.03)


def test_a_track_cut_only_at_a_side_keeps_its_estimate() -> None:
    assoc = Associator(radius_m=0.04, cut_span_max_m=0.05)
    (u,) = assoc.update([_sighting(0.30, edge_x_m=None, truncated=True)], 0.0)
    assert u.track.target_cart_xy_m(0.0) == pytest.approx((0.30, 0.1))
    assert u.track.target_radius_m == pytest.approx(0.03)


def test_the_setting_reaches_the_associator_from_the_config() -> None:
    from edge.config import load_config

    cfg = load_config(None, ["targets.cut_span_max_m=0.02"])
    assert Associator.from_config(cfg.targets).cut_span_max_m == 0.02
    with pytest.raises(ValueError, match="cut_span_max_m"):
        Associator(radius_m=0.04, cut_span_max_m=-0.01)
