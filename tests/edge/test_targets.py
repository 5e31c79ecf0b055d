import math

import numpy as np
import pytest

from edge.targets import (
    Associator,
    Odometer,
    Sighting,
    box_touches_edge,
    claimed_peaks_px,
    describe_centre_source,
    needs_decoder,
    send_by_x_m,
    spray_point_px,
    unseen_reach_m,
    view_near_x_m,
)


def s(x: float, y: float, frame: int, conf: float = 0.9, truncated: bool = False) -> Sighting:
    return Sighting(
        x_cart_m=x,
        y_cart_m=y,
        confidence=conf,
        radius_m=0.03,
        frame_index=frame,
        t_capture_ns=frame,
        truncated=truncated,
    )


def test_odometer_integrates_and_interpolates() -> None:
    odo = Odometer()
    odo.advance(0, 1.0)
    odo.advance(1_000_000_000, 2.0)  # 1 m after 1 s at 1 m/s
    assert odo.at(500_000_000) == pytest.approx(0.5)
    assert odo.at(1_500_000_000) == pytest.approx(2.0)  # extrapolated at 2 m/s
    odo.advance(2_000_000_000, 0.0)
    assert odo.at(1_500_000_000) == pytest.approx(2.0)
    assert odo.at(3_000_000_000) == pytest.approx(3.0)
    assert Odometer().at(5) == 0.0


def test_same_plant_seen_in_overlapping_frames_gets_one_id() -> None:
    a = Associator(radius_m=0.04)
    # The cart moves 0.1 m per frame: the plant's cart x shrinks by 0.1 each frame.
    first = a.update([s(0.6, 0.1, 0), s(0.5, -0.2, 0)], odometer_at_capture_m=0.0)
    assert [u.is_new for u in first] == [True, True]
    ids = {round(u.track.y_m, 2): u.track.target_id for u in first}
    second = a.update([s(0.505, 0.102, 1), s(0.398, -0.199, 1), s(0.3, 0.0, 1)], odometer_at_capture_m=0.1)
    new = [u for u in second if u.is_new]
    old = [u for u in second if not u.is_new]
    assert len(new) == 1 and len(old) == 2
    assert {round(u.track.y_m, 1): u.track.target_id for u in old} == {0.1: ids[0.1], -0.2: ids[-0.2]}
    assert len({u.track.target_id for u in second}) == 3


def test_two_close_plants_stay_two_and_passed_plants_are_forgotten() -> None:
    a = Associator(radius_m=0.04, forget_behind_m=0.3)
    a.update([s(0.5, 0.0, 0), s(0.5, 0.1, 0)], 0.0)
    upd = a.update([s(0.4, 0.0, 1), s(0.4, 0.1, 1)], 0.1)
    assert [u.is_new for u in upd] == [False, False]
    assert len(a.tracks) == 2
    a.update([], 1.0)  # the cart has moved 1 m: both plants are 0.5 m behind it
    assert a.tracks == []


def test_moved_estimate_is_flagged_for_an_update() -> None:
    a = Associator(radius_m=0.05, update_move_m=0.01)
    (u,) = a.update([s(0.5, 0.0, 0)], 0.0)
    u.track.sent_xy_odom_m = (u.track.x_odom_m, u.track.y_m)
    (u2,) = a.update([s(0.53, 0.0, 1)], 0.0)
    assert not u2.is_new and u2.moved  # median of 0.50 and 0.53 moved 1.5 cm
    (u3,) = a.update([s(0.50, 0.0, 2)], 0.0)
    assert not u3.moved


def test_empty_frames() -> None:
    a = Associator(radius_m=0.04)
    assert a.update([], 0.0) == []
    with pytest.raises(ValueError):
        Associator(radius_m=0)


def test_a_plant_cut_by_the_image_edge_gives_way_to_whole_views() -> None:
    a = Associator(radius_m=0.04, update_move_m=0.01)
    cut = s(0.52, 0.1, 0, truncated=True)
    (u0,) = a.update([cut], 0.0)
    assert u0.is_new and u0.track.x_odom_m == pytest.approx(0.52)  # only a cut view so far: it counts
    u0.track.sent_xy_odom_m = (u0.track.x_odom_m, u0.track.y_m)
    (u1,) = a.update([s(0.40, 0.1, 1)], 0.1)  # the whole plant: odom x 0.50
    assert u1.track.target_id == u0.track.target_id
    assert u1.track.x_odom_m == pytest.approx(0.50) and u1.moved  # the whole view alone, re-sent
    u1.track.sent_xy_odom_m = (u1.track.x_odom_m, u1.track.y_m)
    bottom = s(0.17, 0.1, 3, truncated=True)
    (u2,) = a.update([bottom], 0.3)  # cut again at the near edge (odom 0.47): ignored
    assert u2.track.x_odom_m == pytest.approx(0.50) and not u2.moved


def test_a_biased_first_view_cut_by_the_margin_leaves_the_whole_views_one_track() -> None:
    """Measured in a real-time drive of the demo field: a plant entering at the top edge was
    first found 5 cm off with a box short of the border; taken as whole, that view made the
    track's estimate and the next whole views (4 cm gate) started a second target. Marked cut
    (centre within the margin), it gives way and the whole views join its track."""
    whole_first = Associator(radius_m=0.04)
    whole_first.update([s(0.46, 0.13, 0)], 0.0)  # biased view, taken as whole: odom 0.46
    whole_first.update([s(0.41, 0.10, 1, truncated=True)], 0.1)  # cut: joins (wide gate), ranks lower
    whole_first.update([s(0.31, 0.10, 2)], 0.2)  # whole: odom 0.51, 5.8 cm from 0.46 -> new plant
    assert whole_first.plants_seen == 2
    cut_first = Associator(radius_m=0.04)
    cut_first.update([s(0.46, 0.13, 0, truncated=True)], 0.0)
    cut_first.update([s(0.41, 0.10, 1, truncated=True)], 0.1)
    (u,) = cut_first.update([s(0.31, 0.10, 2)], 0.2)
    assert cut_first.plants_seen == 1 and u.track.x_odom_m == pytest.approx(0.51)
    assert u.track.y_m == pytest.approx(0.10)


def test_box_touches_edge() -> None:
    assert box_touches_edge((0.0, 100.0, 50.0, 150.0), (1200, 800))
    assert box_touches_edge((100.0, 100.0, 150.0, 798.5), (1200, 800))
    assert not box_touches_edge((10.0, 10.0, 1180.0, 780.0), (1200, 800))


def test_cut_views_of_one_plant_at_both_edges_stay_one_target() -> None:
    """A plant entering at the top edge (centre biased short) and leaving at the bottom (biased
    long) is one track: cut views match within the wider gate; two whole plants 6 cm apart stay two."""
    a = Associator(radius_m=0.04)
    (u0,) = a.update([s(0.47, 0.10, 0, truncated=True)], 0.0)  # truly at odom 0.52, seen 5 cm short
    (u1,) = a.update([s(0.42, 0.10, 1)], 0.1)  # whole: odom 0.52
    (u2,) = a.update([s(0.14, 0.10, 3, truncated=True)], 0.32)  # leaving, cut: odom 0.46, 6 cm off
    assert u0.track.target_id == u1.track.target_id == u2.track.target_id
    assert u2.track.x_odom_m == pytest.approx(0.52) and a.plants_seen == 1
    b = Associator(radius_m=0.04)
    b.update([s(0.50, 0.10, 0)], 0.0)
    (new,) = [u for u in b.update([s(0.40, 0.16, 1)], 0.1) if u.is_new]  # whole, 6 cm across: another plant
    assert b.plants_seen == 2 and new.track.y_m == pytest.approx(0.16)


def test_a_track_whose_first_send_was_dropped_is_offered_again() -> None:
    """The first sighting's send was dropped (e.g. low confidence at the edge, a stale frame):
    the next sighting offers it again, even without moving; once sent, only a move re-sends."""
    a = Associator(radius_m=0.04, update_move_m=0.01)
    (u0,) = a.update([s(0.50, 0.0, 0)], 0.0)
    assert u0.is_new and u0.track.sent_xy_odom_m is None  # the daemon dropped it: nothing sent
    (u1,) = a.update([s(0.40, 0.0, 1)], 0.1)
    assert not u1.is_new and u1.moved  # offered again
    u1.track.sent_xy_odom_m = (u1.track.x_odom_m, u1.track.y_m)  # this time it went out
    (u2,) = a.update([s(0.30, 0.0, 2)], 0.2)
    assert not u2.moved


def test_each_update_names_the_sighting_it_came_from() -> None:
    """The daemon colours each detection by its track through ``Update.sighting``."""
    a = Associator(radius_m=0.04)
    a.update([s(0.6, 0.1, 0), s(0.5, -0.2, 0)], odometer_at_capture_m=0.0)
    frame = [s(0.3, 0.0, 1), s(0.398, -0.199, 1), s(0.505, 0.102, 1)]  # new, then the two known ones
    updates = a.update(frame, odometer_at_capture_m=0.1)
    assert sorted(u.sighting for u in updates) == [0, 1, 2]
    for u in updates:
        seen = frame[u.sighting]
        assert abs(u.track.y_m - seen.y_cart_m) < 0.01
        assert u.is_new == (u.sighting == 0)


def v(x: float, y: float, frame: int, off: float, truncated: bool = False) -> Sighting:
    """A sighting ``off`` of the way from the image centre to a corner."""
    return Sighting(
        x_cart_m=x,
        y_cart_m=y,
        confidence=0.9,
        radius_m=0.03,
        frame_index=frame,
        t_capture_ns=frame,
        truncated=truncated,
        off_centre=off,
    )


def test_a_lone_peripheral_view_sends_nothing_until_confirmed() -> None:
    """confirm_hits = 2: one whole view near the image's rim (a plant part detected apart, a
    stray) is held; a second sighting confirms it; a central whole view confirms at once."""
    a = Associator(radius_m=0.04, confirm_hits=2, confirm_by_x_m=0.06)
    (u0,) = a.update([v(0.20, 0.25, 0, off=0.8)], 0.0)
    assert u0.is_new and not u0.send and not u0.track.confirmed
    (u1,) = a.update([v(0.14, 0.25, 1, off=0.7)], 0.06)
    assert u1.track is u0.track and u1.send and u1.track.confirmed
    (c0,) = a.update([v(0.15, -0.05, 2, off=0.2)], 0.1)
    assert c0.is_new and c0.send  # central and whole: sure at once
    (cut,) = a.update([v(0.21, -0.25, 3, off=0.4, truncated=True)], 0.1)
    assert not cut.send  # a cut view is never "central"


def test_a_held_plant_about_to_reach_the_bar_is_sent() -> None:
    a = Associator(radius_m=0.04, confirm_hits=2, confirm_by_x_m=0.06)
    (far,) = a.update([v(0.20, 0.3, 0, off=0.9)], 0.0)
    (near,) = a.update([v(0.05, -0.3, 1, off=0.9)], 0.0)
    assert not far.send and near.send


def test_a_held_plant_is_sent_on_the_last_view_that_can_still_be_in_time() -> None:
    """A lone peripheral view is held while a later view could still send it, and sent when it
    lies at or below the frame's send_by_x_m."""
    a = Associator(radius_m=0.04, confirm_hits=2, confirm_by_x_m=0.06)
    (held,) = a.update([v(0.30, 0.25, 0, off=0.8)], 0.0, send_by_x_m=0.29)
    assert not held.send and not held.track.confirmed
    (now,) = a.update([v(0.30, -0.25, 1, off=0.8)], 0.0, send_by_x_m=0.30)
    assert now.is_new and now.send and now.track.confirmed  # no later view is in time: now or never
    (cut,) = a.update([v(0.20, 0.0, 2, off=0.8, truncated=True)], 0.0, send_by_x_m=0.25)
    assert cut.send  # a cut view too: its plant would be sprayed nowhere else
    (off,) = a.update([v(0.10, 0.1, 3, off=0.8)], 0.0)
    assert not off.send  # without send_by_x_m only confirm_by_x_m (0.06) sends a held plant


def test_send_by_is_where_the_next_view_still_sees_the_plant_in_time() -> None:
    def by(speed: float, latency: float, interval: float) -> float:
        return send_by_x_m(
            view_near_x_m=0.08,
            spray_radius_m=0.03,
            speed_mps=speed,
            latency_s=latency,
            frame_interval_s=interval,
        )

    assert by(1.0, 0.03, 0.05) == pytest.approx(0.08 + 0.05)  # the near edge rules, one frame on
    assert by(2.0, 0.08, 0.1) == pytest.approx(0.03 + 0.16 + 0.2)  # the latency line rules
    assert by(0.0, 0.5, 1.0) == pytest.approx(0.08)  # a stopped cart: the plant stays in view
    assert by(-1.0, 0.5, 1.0) == pytest.approx(0.08)


def test_the_views_near_edge_is_where_every_y_of_the_footprint_still_sees() -> None:
    square = [[0.5, -0.3], [0.5, 0.3], [0.08, 0.3], [0.08, -0.3]]
    assert view_near_x_m(np.array(square)) == pytest.approx(0.08)
    yawed = [[0.52, -0.3], [0.48, 0.3], [0.06, 0.3], [0.10, -0.3]]  # the near edge slants
    assert view_near_x_m(np.array(yawed)) == pytest.approx(0.10)
    assert view_near_x_m(np.array([[np.nan, 0.0]] * 4)) == -math.inf


def test_the_estimate_is_the_median_of_the_best_views() -> None:
    a = Associator(radius_m=0.04, update_move_m=0.005)
    a.update([v(0.50, 0.10, 0, off=0.75)], 0.0)  # whole but peripheral, 2 cm off
    (u1,) = a.update([v(0.38, 0.10, 1, off=0.3)], 0.1)  # central: odom 0.48
    assert u1.track.x_odom_m == pytest.approx(0.48) and u1.moved
    u1.track.sent_xy_odom_m = (u1.track.x_odom_m, u1.track.y_m)  # the daemon sent it
    (u2,) = a.update([v(0.20, 0.10, 2, off=0.7)], 0.3)  # peripheral again (odom 0.50): ignored
    assert u2.track.x_odom_m == pytest.approx(0.48) and not u2.send


def test_confirmation_settings_are_checked() -> None:
    with pytest.raises(ValueError, match="confirm_hits"):
        Associator(radius_m=0.04, confirm_hits=0)


def test_a_plant_detected_in_two_pieces_in_one_frame_is_one_track() -> None:
    a = Associator(radius_m=0.04, same_frame_merge_m=0.03)
    (first,) = a.update([s(0.5, 0.0, 0)], 0.0)
    # Next frame: the plant again, plus a piece of it 2 cm off (not matched: one sighting per
    # track and frame), and a real second plant 6 cm away.
    upd = a.update([s(0.42, 0.0, 1), s(0.42, 0.02, 1, conf=0.6), s(0.42, -0.06, 1)], 0.1)
    assert [u.sighting for u in upd] == [0, 2]
    assert upd[0].track is first.track and upd[1].is_new
    assert len(a.tracks) == 2
    assert a.pieces == {1: first.track.target_id}  # the piece is drawn as the plant it belongs to
    a.update([s(0.34, 0.0, 2)], 0.2)
    assert a.pieces == {}


def test_of_two_new_pieces_the_more_confident_one_starts_the_track() -> None:
    a = Associator(radius_m=0.04, same_frame_merge_m=0.03)
    (u,) = a.update([s(0.5, 0.0, 0, conf=0.6), s(0.5, 0.02, 0, conf=0.9)], 0.0)
    assert u.sighting == 1 and u.track.y_m == pytest.approx(0.02)
    assert a.pieces == {0: u.track.target_id}
    off = Associator(radius_m=0.04)  # same_frame_merge_m = 0: every sighting is a plant
    assert len(off.update([s(0.5, 0.0, 0, conf=0.6), s(0.5, 0.02, 0, conf=0.9)], 0.0)) == 2
    with pytest.raises(ValueError, match="same_frame_merge_m"):
        Associator(radius_m=0.04, same_frame_merge_m=-0.01)


def test_the_association_is_built_from_the_targets_config() -> None:
    """``nutsedge run`` and the benchmarks build it from ``[targets]``; an override replaces one
    setting, and a misspelt one is refused instead of ignored."""
    import dataclasses

    from edge.config_schema import TargetsConfig

    cfg = dataclasses.replace(
        TargetsConfig(), association_radius_m=0.05, confirm_hits=3, same_frame_merge_m=0.02
    )
    a = Associator.from_config(cfg)
    assert (a.radius_m, a.confirm_hits, a.same_frame_merge_m) == (0.05, 3, 0.02)
    assert (a.confirm_by_x_m, a.central_off_centre) == (cfg.confirm_by_x_m, cfg.central_off_centre)
    b = Associator.from_config(cfg, same_frame_merge_m=0.0)
    assert b.same_frame_merge_m == 0.0 and b.confirm_hits == 3
    with pytest.raises(TypeError, match="unknown setting"):
        Associator.from_config(cfg, same_frame_merge=0.0)


def test_the_spray_point_is_halfway_between_head_and_decoder_or_whichever_exists() -> None:
    head, dec = (100.0, 40.0), (110.0, 60.0)
    assert spray_point_px(head, dec, "mean") == (105.0, 50.0)
    assert spray_point_px(head, dec, "model") == head
    assert spray_point_px(head, dec, "decoder") == dec
    # A mask with no skeleton: the head alone, whatever the source; a file without the head: the decoder.
    assert spray_point_px(head, None, "mean") == head
    assert spray_point_px(head, None, "decoder") == head
    assert spray_point_px(None, dec, "mean") == dec
    assert spray_point_px(None, dec, "model") == dec
    assert spray_point_px(None, None, "mean") is None


def test_the_peak_source_takes_the_peak_a_detection_holds_else_the_mean() -> None:
    head, dec, peak = (100.0, 40.0), (110.0, 60.0), (90.0, 45.0)
    assert spray_point_px(head, dec, "peak", peak) == peak  # weight 1: the peak itself
    assert spray_point_px(head, dec, "peak", peak, 0.75) == pytest.approx(
        (0.75 * 90 + 0.25 * 105, 0.75 * 45 + 0.25 * 50)
    )
    assert spray_point_px(head, None, "peak", peak, 0.5) == pytest.approx(
        (95.0, 42.5)
    )  # head alone as the mean
    assert spray_point_px(head, dec, "peak", peak, 0.0) == pytest.approx((105.0, 50.0))
    assert spray_point_px(head, dec, "peak", None) == (105.0, 50.0)
    assert spray_point_px(head, dec, "mean", peak) == (105.0, 50.0)  # other sources ignore the peak
    boxes = [(0.0, 0.0, 100.0, 100.0), (200.0, 0.0, 300.0, 100.0), (0.0, 200.0, 50.0, 250.0)]
    peaks = np.array([[20.0, 20.0], [55.0, 45.0], [260.0, 90.0]])
    # The first box holds the peak nearest its centre (55, 45), not the one nearer a corner; the
    # third holds none.
    assert claimed_peaks_px(boxes, peaks) == [(55.0, 45.0), (260.0, 90.0), None]
    assert claimed_peaks_px(boxes, None) == [None, None, None]
    assert claimed_peaks_px(boxes, np.zeros((0, 2))) == [None, None, None]


def test_the_peak_is_blended_with_the_point_peak_blend_names() -> None:
    head, dec, peak = (100.0, 40.0), (110.0, 60.0), (90.0, 44.0)
    assert spray_point_px(head, dec, "peak", peak, 0.75, "model") == pytest.approx(
        (0.75 * 90 + 0.25 * 100, 0.75 * 44 + 0.25 * 40)
    )
    assert spray_point_px(head, dec, "peak", peak, 0.5, "decoder") == pytest.approx((100.0, 52.0))
    # No peak held: the blend's own point, not the mean.
    assert spray_point_px(head, dec, "peak", None, 0.75, "model") == head
    assert spray_point_px(head, dec, "peak", None, 0.75, "decoder") == dec
    # No head (a file without one): the decoder, as for "model" alone.
    assert spray_point_px(None, dec, "peak", None, 0.75, "model") == dec


def test_the_decoder_is_needed_only_where_a_spray_point_uses_it() -> None:
    head, peak = (100.0, 40.0), (90.0, 44.0)
    assert needs_decoder(head, peak, "peak", 0.75, "mean")
    assert not needs_decoder(head, peak, "peak", 0.75, "model")
    assert not needs_decoder(head, None, "peak", 0.75, "model")
    assert needs_decoder(None, peak, "peak", 0.75, "model")  # no head: the decoder's point
    assert not needs_decoder(None, peak, "peak", 1.0, "mean")  # the peak itself
    assert needs_decoder(head, None, "peak", 1.0, "mean")  # no peak: the mean
    assert needs_decoder(head, peak, "peak", 0.75, "decoder")
    assert not needs_decoder(head, None, "model")
    assert needs_decoder(None, None, "model")
    assert needs_decoder(head, None, "mean") and needs_decoder(head, None, "decoder")


def test_the_centre_source_is_described_as_it_is_used() -> None:
    assert (
        describe_centre_source("mean", has_head=True)
        == "the mean of the centre head and the skeleton decoder"
    )
    assert describe_centre_source("model", has_head=True) == "the centre head"
    assert describe_centre_source("decoder", has_head=True) == "the skeleton decoder"
    assert describe_centre_source("mean", has_head=False) == "the skeleton decoder"
    assert describe_centre_source("peak", has_head=True, has_map=True) == (
        "the centre map's peak each detection holds, else the mean of the centre head and the skeleton decoder"
    )
    assert describe_centre_source("peak", has_head=True, has_map=True, peak_weight=0.5) == (
        "0.5 of the way from the mean of the centre head and the skeleton decoder to the centre map's peak "
        "each detection holds"
    )
    assert describe_centre_source("peak", has_head=True, has_map=False) == (
        "the mean of the centre head and the skeleton decoder"
    )
    assert describe_centre_source("peak", has_head=True, has_map=True, peak_weight=0.75, blend="model") == (
        "0.75 of the way from the centre head to the centre map's peak each detection holds"
    )
    assert describe_centre_source("peak", has_head=True, has_map=False, blend="model") == "the centre head"


def test_the_unseen_part_of_the_reach_is_what_the_footprint_leaves_on_each_side() -> None:
    import numpy as np

    rect = np.array([[0.5, -0.3], [0.5, 0.3], [0.1, 0.3], [0.1, -0.3]])
    assert unseen_reach_m(rect, (-0.35, 0.35)) == pytest.approx((0.05, 0.05))
    assert unseen_reach_m(rect, (-0.25, 0.3)) == (0.0, 0.0)
    # A yawed camera: the span seen at every x is between the second-lowest and second-highest y.
    trapezoid = np.array([[0.5, -0.32], [0.5, 0.28], [0.1, 0.31], [0.1, -0.29]])
    assert unseen_reach_m(trapezoid, (-0.35, 0.35)) == pytest.approx((0.06, 0.07))
    assert unseen_reach_m(np.full((4, 2), np.nan), (-0.35, 0.35)) == (float("inf"), float("inf"))
