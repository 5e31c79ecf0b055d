"""Skeleton decoder (III-B.4): known skeletons in, the same skeleton and centre out."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from helpers.synthetic_plants import SyntheticPlant, degrade_map, plant_box, plant_map, random_plant, star

from edge.skeleton import DecoderParams, box_map_from_roi, decode_frame, decode_instance, thin
from train.metrics.skeleton_similarity import skeleton_similarity

KNOWN = star((200.3, 180.7), [10, 85, 160, 230, 300], [70, 110, 90, 60, 120])


def _centre_error(plant: SyntheticPlant, centre: tuple[float, float] | None) -> float:
    assert centre is not None
    return math.hypot(centre[0] - plant.centre_px[0], centre[1] - plant.centre_px[1])


def test_nspm_of_known_skeleton_decodes_to_it() -> None:
    d = decode_instance(plant_map(KNOWN), offset_uv_px=KNOWN.box_xyxy_px[:2])
    c_fwd = skeleton_similarity(d.skeleton_mask, KNOWN.segments_px, 5.0, s_o_offset_uv_px=d.offset_uv_px)
    c_back = skeleton_similarity(KNOWN.segments_px, d.skeleton_uv_px, 5.0)
    err = _centre_error(KNOWN, d.centre_px)
    print(f"C_s {c_fwd:.3f} / {c_back:.3f}, centre error {err:.2f} px, leaves {d.n_leaves}")
    assert c_fwd >= 0.95 and c_back >= 0.95
    assert err <= 2.0
    assert d.centre_method == "segments"
    assert d.n_leaves == 5
    # Each fitted segment runs from near the centre to near a true tip.
    tips = KNOWN.segments_px[:, 2:]
    for seg in d.segments_px:
        assert math.hypot(*(seg[:2] - np.array(KNOWN.centre_px))) < 4.0
        # a tip at the box edge keeps the ridge up to the edge: off by at most the 6 px box pad
        assert np.min(np.hypot(*(tips - seg[2:]).T)) < 7.0
    assert 0.9 < d.mean_prob <= 1.0


def test_model_like_map_still_gives_the_centre() -> None:
    rng = np.random.default_rng(3)
    errors = []
    for _ in range(10):
        m = degrade_map(plant_map(KNOWN), rng)
        d = decode_instance(m, offset_uv_px=KNOWN.box_xyxy_px[:2])
        errors.append(_centre_error(KNOWN, d.centre_px))
    print("centre errors", np.round(errors, 2))
    assert float(np.median(errors)) < 6.0


@pytest.mark.parametrize("shape", [(0, 0), (0, 7), (30, 40)])
def test_empty_and_zero_maps_decode_to_nothing(shape: tuple[int, int]) -> None:
    d = decode_instance(np.zeros(shape, np.float32), offset_uv_px=(5, 6))
    assert d.centre_px is None and d.centre_method == "none"
    assert d.segments_px.shape == (0, 4) and not d.skeleton_mask.any()
    assert d.skeleton_mask.shape == shape


def test_nan_map_is_zero_and_wrong_rank_is_an_error() -> None:
    assert decode_instance(np.full((20, 20), np.nan, np.float32)).centre_px is None
    with pytest.raises(ValueError, match="2-D"):
        decode_instance(np.zeros((2, 3, 4), np.float32))


def test_plant_cut_by_the_frame_border() -> None:
    frame_hw = (800, 1200)
    plant = star((25.0, 400.0), [0, 60, 120, 180, 250], [100, 90, 80, 110, 70])
    box = plant_box(plant.segments_px, pad_px=6.0, frame_hw=frame_hw)
    clipped = SyntheticPlant(segments_px=plant.segments_px, centre_px=plant.centre_px, box_xyxy_px=box)
    assert box[0] == 0
    d = decode_instance(plant_map(clipped), offset_uv_px=box[:2])
    err = _centre_error(plant, d.centre_px)
    print("border centre error", err)
    assert err <= 3.0
    assert d.n_leaves >= 3  # 120°, 180° and 250° leave the frame within 25-50 px


def test_single_leaf_falls_back_to_the_centroid() -> None:
    plant = star((50.0, 50.0), [0], [100])
    d = decode_instance(plant_map(plant), offset_uv_px=plant.box_xyxy_px[:2])
    assert d.centre_method == "centroid"
    assert d.centre_px is not None and abs(d.centre_px[1] - 50.0) < 2.0


def test_thin_gives_one_pixel_lines() -> None:
    mask = np.zeros((30, 60), bool)
    mask[10:17, 5:55] = True  # a 7 px thick bar
    t = thin(mask)
    assert t.any()
    assert (t.sum(axis=0) <= 1).all()  # one pixel across the bar
    assert t[:, 10:50].any(axis=0).all()  # and still continuous along it
    assert not thin(np.zeros((4, 4), bool)).any()


def test_decode_frame_and_params_checks() -> None:
    rng = np.random.default_rng(0)
    plants = [random_plant(rng, centre_px=(200.0 + 300 * k, 300.0)) for k in range(3)]
    out = decode_frame(
        [plant_map(p) for p in plants], [p.box_xyxy_px[:2] for p in plants], scores=[0.9, 0.8, 0.7]
    )
    assert [d.score for d in out] == [0.9, 0.8, 0.7]
    for p, d in zip(plants, out, strict=True):
        assert _centre_error(p, d.centre_px) < 10.0
    with pytest.raises(ValueError, match="offsets"):
        decode_frame([np.zeros((3, 3), np.float32)], [])
    with pytest.raises(ValueError, match="threshold"):
        DecoderParams(threshold=1.5)


def test_box_map_from_roi_clips_to_the_frame() -> None:
    roi = np.ones((28, 28), np.float32)
    m, off = box_map_from_roi(roi, (-10.2, 5.0, 50.0, 45.5), (40, 100))
    assert off == (0, 5) and m.shape == (35, 50)
    empty, _ = box_map_from_roi(roi, (10, 10, 10, 20), (40, 100))
    assert empty.shape == (0, 0)


def test_the_centre_check_cuts_the_tail_of_the_centre_error_on_model_like_maps() -> None:
    """centre_peak_sigma_px: where the leaves' meeting point disagrees with both the blurred
    peak and the centroid, their median is the centre; on badly degraded maps that shortens the
    error's tail (p95) and does not worsen its median."""
    rng = np.random.default_rng(5)
    errors: dict[bool, list[float]] = {True: [], False: []}
    for _ in range(150):
        plant = random_plant(rng, centre_px=(300.0, 300.0))
        m = degrade_map(plant_map(plant), rng, peak=0.6, blotch_depth=0.7, noise_std=0.08)
        for on in (True, False):
            params = DecoderParams() if on else replace(DecoderParams(), centre_peak_sigma_px=None)
            d = decode_instance(m, params=params, offset_uv_px=plant.box_xyxy_px[:2])
            errors[on].append(math.inf if d.centre_px is None else math.dist(d.centre_px, plant.centre_px))
    with_check, without = np.array(errors[True]), np.array(errors[False])
    assert np.percentile(with_check, 95) < 0.95 * np.percentile(without, 95)
    assert np.percentile(with_check, 50) <= np.percentile(without, 50)


def test_a_centre_head_centre_replaces_the_decoders_and_keeps_the_skeleton() -> None:
    prob, off = plant_map(KNOWN), KNOWN.box_xyxy_px[:2]
    plain = decode_instance(prob, offset_uv_px=off)
    head = decode_instance(prob, offset_uv_px=off, centre_px=(210.0, 175.0))
    assert head.centre_px == (210.0, 175.0) and head.centre_method == "head"
    assert np.array_equal(head.skeleton_mask, plain.skeleton_mask)
    assert np.array_equal(head.segments_px, plain.segments_px)
    # An empty map still has the head's centre; a non-finite one is ignored.
    empty = decode_instance(np.zeros((40, 40), np.float32), centre_px=(5.0, 6.0))
    assert empty.centre_px == (5.0, 6.0) and empty.centre_method == "head" and not empty.skeleton_mask.any()
    nan = decode_instance(prob, offset_uv_px=off, centre_px=(float("nan"), 1.0))
    assert nan.centre_px == plain.centre_px and nan.centre_method == plain.centre_method
