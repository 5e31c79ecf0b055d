import math

import numpy as np
import pytest

from train.synth.nspm import (
    fit_sigma_half_normal,
    mask_skeleton_distances_px,
    nspm_box,
    nspm_image,
    point_segment_distance_px,
)


def test_point_segment_distance_by_hand() -> None:
    seg = np.array([[0, 0, 10, 0]], np.float32)
    pts = np.array([[5, 3], [-4, 3], [13, -4], [10, 0]], np.float32)
    d = point_segment_distance_px(pts, seg)[:, 0]
    np.testing.assert_allclose(d, [3.0, 5.0, 5.0, 0.0], atol=1e-6)


def test_nspm_values_by_hand() -> None:
    # Segment (0,0)-(10,0), σ = 2; pixel (u, v) is sampled at (u + 0.5, v + 0.5).
    p = nspm_box(np.array([[0, 0, 10, 0]]), (0, 0, 12, 6), sigma_px=2.0)
    assert p.shape == (6, 12)
    assert p[2, 5] == pytest.approx(math.exp(-(2.5**2) / 8), rel=1e-5)  # d = 2.5
    assert p[0, 11] == pytest.approx(math.exp(-(1.5**2 + 0.5**2) / 8), rel=1e-5)  # past the end
    assert p.max() <= 1.0


def test_nspm_sum_is_clipped_to_one_and_zero_outside_box() -> None:
    segs = np.array([[0, 5, 20, 5], [0, 5.2, 20, 5.2]])  # two overlapping leaves sum to ~2
    img = nspm_image([segs], np.array([[2, 2, 15, 9]]), (12, 24), sigma_px=3.0)
    assert img.max() == pytest.approx(1.0)
    assert img[:, 15:].max() == 0.0 and img[:2].max() == 0.0 and img[:, :2].max() == 0.0
    assert img[5, 8] == pytest.approx(1.0)


def test_nspm_empty_inputs() -> None:
    assert nspm_image([], np.zeros((0, 4)), (5, 7)).shape == (5, 7)
    assert nspm_box(np.zeros((0, 4)), (0, 0, 4, 4)).max() == 0.0
    assert nspm_box(np.array([[0, 0, 1, 1]]), (3, 3, 3, 5)).shape == (2, 0)
    with pytest.raises(ValueError, match="skeletons but"):
        nspm_image([np.zeros((1, 4))], np.zeros((0, 4)), (5, 5))


def test_overlapping_boxes_take_the_larger_value() -> None:
    a = nspm_image([np.array([[0, 4, 10, 4]])], np.array([[0, 0, 10, 8]]), (8, 10), 2.0)
    b = nspm_image([np.array([[0, 6, 10, 6]])], np.array([[0, 0, 10, 8]]), (8, 10), 2.0)
    both = nspm_image(
        [np.array([[0, 4, 10, 4]]), np.array([[0, 6, 10, 6]])], np.array([[0, 0, 10, 8]] * 2), (8, 10), 2.0
    )
    np.testing.assert_allclose(both, np.maximum(a, b))


def test_sigma_fit_recovers_a_known_sigma() -> None:
    rng = np.random.default_rng(3)
    d = np.abs(rng.normal(0, 7.0, 20000))
    assert fit_sigma_half_normal(d) == pytest.approx(7.0, rel=0.02)
    with pytest.raises(ValueError):
        fit_sigma_half_normal(np.zeros(0))


def test_sigma_fit_from_a_drawn_mask() -> None:
    # Each pixel at distance d from a horizontal midrib is nutsedge with probability
    # exp(-d²/2σ²), σ = 5: the pixel-count histogram over d is then half-normal with σ = 5.
    rng = np.random.default_rng(0)
    vs, _ = np.mgrid[0:200, 50:350]
    d_true = np.abs(vs + 0.5 - 100.0)
    mask = np.zeros((200, 400), bool)
    mask[:, 50:350] = rng.random(d_true.shape) < np.exp(-(d_true**2) / (2 * 5.0**2))
    d = mask_skeleton_distances_px(mask, np.array([[50, 100, 350, 100]]))
    assert fit_sigma_half_normal(d) == pytest.approx(5.0, rel=0.05)
