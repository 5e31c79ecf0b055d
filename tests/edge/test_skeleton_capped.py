"""Skeleton decoder at a capped map resolution (DecoderParams.max_map_side_px), III-B.4.

A capped decode must agree with the box-resolution decode and with the truth, and map every
output back to frame pixels: segments and centre in continuous frame px, the skeleton mask at
the input map's shape.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
from helpers.synthetic_plants import degrade_map, plant_map, star

from edge.skeleton import (
    DecoderParams,
    box_map_from_roi,
    decode_instance,
    params_at_scale,
    reduced_map_shape,
    remove_staircases,
    thin,
)
from train.metrics.skeleton_similarity import as_pixels, nearest_distance_px, skeleton_similarity

FULL = DecoderParams(max_map_side_px=None)
CAPPED = DecoderParams()  # the default cap


# A large plant: its box is ~290 × 270 px, so the default cap reduces it ~3.6×.
BIG = star((611.7, 402.2), [5, 70, 140, 200, 255, 320], [140, 120, 135, 140, 125, 110])


def _err(c: tuple[float, float] | None, ref: tuple[float, float]) -> float:
    assert c is not None
    return math.hypot(c[0] - ref[0], c[1] - ref[1])


def test_default_cap_reduces_big_maps_only() -> None:
    assert CAPPED.max_map_side_px is not None and 64 <= CAPPED.max_map_side_px <= 96
    assert reduced_map_shape((290, 271), 80) == (80, 75)
    assert reduced_map_shape((60, 70), 80) == (60, 70)
    assert reduced_map_shape((3, 900), 80) == (1, 80)  # never 0 px
    assert reduced_map_shape((290, 271), None) == (290, 271)
    with pytest.raises(ValueError, match="max_map_side_px"):
        DecoderParams(max_map_side_px=8)


def test_params_scale_with_the_map() -> None:
    p = params_at_scale(DecoderParams(), 0.25)
    assert p.max_map_side_px is None
    assert p.blur_sigma_px == pytest.approx(0.5) and p.orientation_sigma_px == pytest.approx(0.75)
    assert p.min_curvature == pytest.approx(DecoderParams().min_curvature * 16)  # ∝ 1/s²
    assert p.centre_disk_px == pytest.approx(2.5) and p.centre_margin_px == pytest.approx(4.0)
    assert p.close_kernel_px == 1 and p.min_leaf_px == 2 and p.min_component_px == 2
    assert params_at_scale(DecoderParams(), 0.6).close_kernel_px == 3  # stays odd
    assert (
        p.threshold == DecoderParams().threshold
        and p.leaf_separation_deg == DecoderParams().leaf_separation_deg
    )


def test_capped_decode_of_a_big_map_agrees_with_box_resolution() -> None:
    m = plant_map(BIG)
    off = BIG.box_xyxy_px[:2]
    assert max(m.shape) > 3 * (CAPPED.max_map_side_px or 0)
    full = decode_instance(m, params=FULL, offset_uv_px=off)
    cap = decode_instance(m, params=CAPPED, offset_uv_px=off)
    assert cap.skeleton_mask.shape == m.shape and cap.offset_uv_px == off
    assert full.centre_px is not None
    between = _err(cap.centre_px, full.centre_px)
    c_fwd = skeleton_similarity(cap.skeleton_uv_px, full.skeleton_uv_px)
    c_back = skeleton_similarity(full.skeleton_uv_px, cap.skeleton_uv_px)
    print(f"capped vs full: centre {between:.2f} px apart, C_s {c_fwd:.3f} / {c_back:.3f}")
    assert between <= 2.0
    assert c_fwd >= 0.9 and c_back >= 0.9
    assert cap.centre_method == full.centre_method == "segments"
    assert cap.n_leaves == full.n_leaves == len(BIG.segments_px)
    assert _err(cap.centre_px, BIG.centre_px) <= 2.0
    assert skeleton_similarity(cap.skeleton_mask, BIG.segments_px, s_o_offset_uv_px=off) >= 0.95
    assert skeleton_similarity(BIG.segments_px, cap.skeleton_uv_px) >= 0.95


def test_capped_decode_of_model_like_maps_agrees_with_box_resolution() -> None:
    # On model-like maps either decode is a few px off the truth (blotches move the ridge), so
    # they are compared over a few seeds: apart by ~2 px at the median, and no further off.
    apart, err_full, err_cap, c_s = [], [], [], []
    for seed in range(6):
        m = degrade_map(plant_map(BIG), np.random.default_rng(seed))
        full = decode_instance(m, params=FULL, offset_uv_px=BIG.box_xyxy_px[:2])
        cap = decode_instance(m, params=CAPPED, offset_uv_px=BIG.box_xyxy_px[:2])
        assert full.centre_px is not None
        apart.append(_err(cap.centre_px, full.centre_px))
        err_full.append(_err(full.centre_px, BIG.centre_px))
        err_cap.append(_err(cap.centre_px, BIG.centre_px))
        c_s.append(skeleton_similarity(cap.skeleton_uv_px, full.skeleton_uv_px))
    print("apart", np.round(apart, 2), "full", np.round(err_full, 2), "capped", np.round(err_cap, 2))
    print("C_s capped vs full", np.round(c_s, 3))
    assert float(np.median(apart)) <= 2.0
    assert float(np.median(err_cap)) <= float(np.median(err_full)) + 1.0
    assert float(np.median(c_s)) >= 0.9


def test_capped_outputs_map_back_to_frame_pixels() -> None:
    # An elongated plant far from the origin: the map is 111 × 303 px, reduced to 29 × 80, so
    # the two axes scale differently (s_x = 80/303, s_y = 29/111) and offsets are large.
    plant = star((903.4, 517.8), [0, 70, 130, 180, 250, 300], [140, 50, 60, 150, 55, 50])
    m = plant_map(plant)
    off = plant.box_xyxy_px[:2]
    d = decode_instance(m, params=CAPPED, offset_uv_px=off)
    assert reduced_map_shape(m.shape, CAPPED.max_map_side_px) != m.shape
    assert d.skeleton_mask.shape == m.shape
    assert _err(d.centre_px, plant.centre_px) <= 2.0
    assert d.n_leaves == 6
    tips = plant.segments_px[:, 2:]
    for seg in d.segments_px:  # frame px: inner end at the centre, outer end at a true tip
        assert math.hypot(*(seg[:2] - np.array(plant.centre_px))) < 4.0
        assert np.min(np.hypot(*(tips - seg[2:]).T)) < 7.0
    assert skeleton_similarity(d.skeleton_mask, plant.segments_px, 5.0, s_o_offset_uv_px=off) >= 0.95
    # Every decoded pixel lies on the plant (the box's 6 px pad aside): C_s the other way is
    # 0.94 here, as at box resolution, only because the decoded lines run on to the box edge.
    dist = nearest_distance_px(as_pixels(d.skeleton_uv_px), as_pixels(plant.segments_px))
    assert float((dist > 5.0).mean()) <= 0.01
    # Moving the map in the frame moves every output by exactly that much.
    moved = decode_instance(m, params=CAPPED, offset_uv_px=(off[0] + 37, off[1] - 11))
    assert moved.centre_px is not None and d.centre_px is not None
    assert moved.centre_px[0] - d.centre_px[0] == pytest.approx(37.0, abs=1e-3)
    assert moved.centre_px[1] - d.centre_px[1] == pytest.approx(-11.0, abs=1e-3)
    np.testing.assert_allclose(moved.segments_px - d.segments_px, [[37, -11, 37, -11]] * 6, atol=1e-3)
    assert np.array_equal(moved.skeleton_mask, d.skeleton_mask)


def test_capped_decode_of_an_edge_pasted_roi_map() -> None:
    # What the edge decodes: a 28×28 RoI map pasted over a 290 px box by box_map_from_roi.
    rng = np.random.default_rng(11)
    roi = np.asarray(
        cv2.resize(degrade_map(plant_map(BIG), rng), (28, 28), interpolation=cv2.INTER_AREA), dtype=np.float32
    )
    m, off = box_map_from_roi(roi, tuple(float(c) for c in BIG.box_xyxy_px), (800, 1200))
    full = decode_instance(m, params=FULL, offset_uv_px=off)
    cap = decode_instance(m, params=CAPPED, offset_uv_px=off)
    errs = (_err(full.centre_px, BIG.centre_px), _err(cap.centre_px, BIG.centre_px))
    print("RoI map centre errors full / capped", errs)
    assert errs[1] <= errs[0] + 2.0
    assert errs[1] <= 12.0  # one 28×28 cell is ~10 px here


@pytest.mark.parametrize("shape", [(1, 500), (500, 2), (17, 300)])
def test_capped_thin_maps_decode_without_error(shape: tuple[int, int]) -> None:
    m = np.zeros(shape, np.float32)
    m[shape[0] // 2, :] = 1.0
    d = decode_instance(m, params=CAPPED, offset_uv_px=(3, 4))
    assert d.skeleton_mask.shape == shape
    assert decode_instance(np.full(shape, np.nan, np.float32), params=CAPPED).centre_px is None


def test_thin_keeps_a_two_pixel_thick_diagonal() -> None:
    # What NMS leaves where a ridge runs between two of its 4 directions. Plain Zhang-Suen
    # (B >= 2) eats such a line from both ends to a few pixels; it must stay a line.
    mask = np.zeros((40, 40), bool)
    for k in range(30):
        mask[5 + k, 5 + k : 7 + k] = True
    t = thin(mask)
    rows = np.flatnonzero(t.any(axis=1))
    assert rows.min() <= 7 and rows.max() >= 32, rows
    line = remove_staircases(t)  # as in the decoder's final mask: one pixel a row inside
    assert (line.sum(axis=1)[rows.min() + 1 : rows.max()] == 1).all()
