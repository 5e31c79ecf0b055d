"""The centre map at the edge (edge/centre_map.py): its check, its peaks, the peak a box holds,
and duplicate removal that keeps a crowded neighbour the map counts as a second plant."""

from __future__ import annotations

import numpy as np
import pytest
from helpers.instances import blob

from edge.centre_map import (
    CentreMapError,
    centre_map_peaks,
    check_centre_map,
    claimed_peak,
    parse_centre_map_spec,
)
from edge.inference import ModelOutputError, mask_nms


def test_peaks_are_local_maxima_over_the_threshold_at_their_sub_cell_mean() -> None:
    m = np.zeros((10, 12), np.float32)
    m[2, 3] = 0.9
    m[2, 4] = 0.45  # pulls the first peak a little to the right
    m[7, 9] = 0.6
    m[7, 1] = 0.3  # under the threshold
    uv, p = centre_map_peaks(m, threshold=0.4, stride_px=8, scale=0.5)
    assert len(uv) == 2 and p.tolist() == pytest.approx([0.9, 0.6])
    # (3.5 · 0.9 + 4.5 · 0.45) / 1.35 cells · 8 px / 0.5 (input px per frame px)
    assert uv[0, 0] == pytest.approx((3.5 * 0.9 + 4.5 * 0.45) / 1.35 * 16)
    assert uv[0, 1] == pytest.approx(2.5 * 16)
    assert uv[1].tolist() == pytest.approx([9.5 * 16, 7.5 * 16])


def test_a_plateau_is_one_peak_however_wide_and_an_empty_map_none() -> None:
    m = np.zeros((8, 10), np.float32)
    m[1, 1] = m[1, 2] = 0.8
    m[4, 2:7] = 0.7  # a 1 x 5 plateau
    m[5:8, 7:10] = 0.9  # a saturated 3 x 3 block at the border
    uv, p = centre_map_peaks(m, threshold=0.5, stride_px=8, scale=1.0)
    assert len(uv) == 3 and p.tolist() == pytest.approx([0.9, 0.8, 0.7])
    uv, p = centre_map_peaks(np.zeros((6, 6), np.float32), threshold=0.5, stride_px=8, scale=1.0)
    assert uv.shape == (0, 2) and p.shape == (0,)


def test_a_box_holds_the_peak_inside_it_nearest_its_centre() -> None:
    peaks = np.array([[50.0, 50.0], [90.0, 52.0], [300.0, 300.0]])
    assert claimed_peak((20.0, 20.0, 100.0, 80.0), peaks) == 0
    assert claimed_peak((70.0, 20.0, 130.0, 80.0), peaks) == 1
    assert claimed_peak((400.0, 400.0, 500.0, 500.0), peaks) == -1
    assert claimed_peak((0.0, 0.0, 10.0, 10.0), np.zeros((0, 2))) == -1


def test_duplicate_removal_keeps_a_crowded_neighbour_the_map_counts_and_drops_a_copy() -> None:
    plant = blob(0.9, (100, 100, 80, 60))
    neighbour = blob(0.8, (118, 104, 80, 60))  # its mask overlaps the plant's by IoU > 0.5
    copy = blob(0.6, (102, 101, 80, 60))
    kept = mask_nms([plant, neighbour, copy], iou_thresh=0.5, prob_thresh=0.5)
    assert [id(i) for i in kept] == [id(plant)]  # without the map, the neighbour goes too
    peaks = np.array([[140.0, 130.0], [158.0, 134.0]])  # one at each true centre
    kept = mask_nms([plant, neighbour, copy], iou_thresh=0.5, prob_thresh=0.5, peaks_uv_px=peaks)
    assert [id(i) for i in kept] == [id(plant), id(neighbour)]
    # A peak-less overlapping box is still a duplicate.
    kept = mask_nms([plant, neighbour], iou_thresh=0.5, prob_thresh=0.5, peaks_uv_px=peaks[:1])
    assert [id(i) for i in kept] == [id(plant)]


def test_a_broken_map_is_refused_by_name() -> None:
    good = np.zeros((1, 48, 72), np.float32)
    assert check_centre_map(good, input_hw=(384, 576), stride_px=8).shape == (48, 72)
    with pytest.raises(ModelOutputError, match=r"\[1, 48, 72\]"):
        check_centre_map(np.zeros((1, 48, 70), np.float32), input_hw=(384, 576), stride_px=8)
    bad = good.copy()
    bad[0, 3, 3] = np.nan
    with pytest.raises(ModelOutputError, match="NaN"):
        check_centre_map(bad, input_hw=(384, 576), stride_px=8)
    bad[0, 3, 3] = 1.5
    with pytest.raises(ModelOutputError, match=r"\[0, 1\]"):
        check_centre_map(bad, input_hw=(384, 576), stride_px=8)


def test_the_spec_is_read_from_the_postprocess_metadata_and_checked() -> None:
    spec = parse_centre_map_spec({"centre_map": {"stride_px": 8, "peak_threshold": 0.4}})
    assert spec is not None and spec.stride_px == 8 and spec.peak_threshold == 0.4
    assert parse_centre_map_spec({"mask_nms_iou": 0.5}) is None
    with pytest.raises(CentreMapError, match="peak_threshold"):
        parse_centre_map_spec({"centre_map": {"stride_px": 8, "peak_threshold": 1.5}})
    with pytest.raises(CentreMapError, match="stride_px"):
        parse_centre_map_spec({"centre_map": {"stride_px": "8", "peak_threshold": 0.4}})
    with pytest.raises(CentreMapError, match="object"):
        parse_centre_map_spec({"centre_map": 0.4})
