import math

import numpy as np
import pytest

from train.materials.procedural import render_nutsedge, render_turf
from train.synth.recombine import Placement, RecombineParams, clip_polygon, clip_segments, recombine


@pytest.fixture(scope="module")
def templates():  # type: ignore[no-untyped-def]
    return [render_nutsedge(np.random.default_rng(i), f"t{i}") for i in range(4)]


@pytest.fixture(scope="module")
def turf() -> np.ndarray:
    return render_turf(300, 400, np.random.default_rng(9))


def _segment_points(seg: np.ndarray, n: int = 20) -> np.ndarray:
    t = np.linspace(0, 1, n)[:, None]
    return np.concatenate([s[:2] + t * (s[2:] - s[:2]) for s in seg]) if len(seg) else np.zeros((0, 2))


def test_transformed_skeleton_stays_inside_the_mask(templates, turf) -> None:  # type: ignore[no-untyped-def]
    for k in range(12):
        rng = np.random.default_rng(k)
        place = Placement(k % 4, float(rng.uniform(0, 2 * math.pi)), (200.0, 150.0))
        img = recombine(turf, templates, rng, placements=[place])
        (plant,) = img.plants
        pts = _segment_points(plant.skeleton_px)
        h, w = plant.mask.shape
        inside = plant.mask[
            np.minimum(pts[:, 1].astype(int), h - 1), np.minimum(pts[:, 0].astype(int), w - 1)
        ]
        assert inside.mean() > 0.97, f"only {inside.mean():.2%} of the skeleton lies in the mask"
        # Centre transformed with the same matrix: it is where the leaves meet.
        d = np.hypot(
            plant.skeleton_px[:, 0] - plant.center_px[0], plant.skeleton_px[:, 1] - plant.center_px[1]
        )
        assert d.min() < 6.0


def test_box_is_the_clipped_extent_of_the_transformed_polygon(templates, turf) -> None:  # type: ignore[no-untyped-def]
    rng = np.random.default_rng(1)
    img = recombine(turf, templates, rng, n_plants=6)
    h, w = turf.shape[:2]
    for p in img.plants:
        inside = clip_polygon(p.polygon_px, w, h)
        assert p.box_xyxy_px == pytest.approx(
            (inside[:, 0].min(), inside[:, 1].min(), inside[:, 0].max(), inside[:, 1].max())
        )
        if p.occluded_fraction == 0:  # the polygon is the mask's outline: their extents agree
            ys, xs = np.nonzero(p.mask)
            x0, y0, x1, y1 = p.box_xyxy_px
            assert abs(xs.min() + 0.5 - x0) <= 1.5 and abs(xs.max() + 0.5 - x1) <= 1.5
            assert abs(ys.min() + 0.5 - y0) <= 1.5 and abs(ys.max() + 0.5 - y1) <= 1.5


def test_plant_cut_by_the_border_is_clipped_consistently(templates, turf) -> None:  # type: ignore[no-untyped-def]
    h, w = turf.shape[:2]
    img = recombine(turf, templates, np.random.default_rng(0), placements=[Placement(0, 0.7, (3.0, 290.0))])
    (p,) = img.plants
    x0, y0, x1, y1 = p.box_xyxy_px
    assert x0 >= 0 and x1 <= w and y0 >= 0 and y1 <= h
    assert x0 == 0.0 and y1 == float(h)  # really cut on two sides
    seg = p.skeleton_px
    assert len(seg) > 0
    assert seg[:, [0, 2]].min() >= 0 and seg[:, [0, 2]].max() <= w and seg[:, [1, 3]].max() <= h
    ys, xs = np.nonzero(p.mask)
    assert xs.min() <= x0 + 1.5 and xs.max() + 1 >= x1 - 1.5 and ys.max() + 1 >= y1 - 1.5


def test_overlap_updates_the_lower_plant(templates, turf) -> None:  # type: ignore[no-untyped-def]
    places = [Placement(1, 0.0, (200.0, 150.0)), Placement(2, 1.0, (205.0, 152.0))]
    img = recombine(turf, templates, np.random.default_rng(0), placements=places)
    lower, upper = img.plants
    assert not (lower.mask & upper.mask).any()
    assert lower.occluded_fraction > 0.02
    assert upper.occluded_fraction == 0.0


def test_value_scale_and_zero_plants(turf) -> None:  # type: ignore[no-untyped-def]
    params = RecombineParams(density_per_mpx=(0, 0), value_scale=(1.2, 1.2))
    img = recombine(turf, [], np.random.default_rng(0), params=params)
    assert img.plants == () and img.value_scale == pytest.approx(1.2)
    assert img.rgb.max(axis=2).mean() > turf.max(axis=2).mean() * 1.1


def test_empty_library_is_refused(turf) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(ValueError, match="no nutsedge templates"):
        recombine(turf, [], np.random.default_rng(0), n_plants=3)


def test_params_are_validated() -> None:
    with pytest.raises(ValueError, match="density_per_mpx"):
        RecombineParams(density_per_mpx=(10, 5))
    with pytest.raises(ValueError, match="value_scale"):
        RecombineParams(value_scale=(0, 1))


def test_clip_polygon_of_a_concave_shape() -> None:
    # A "U" whose arms leave the image at the top: the clipped extent is the part inside.
    u = np.array([[1, -5], [3, -5], [3, 4], [7, 4], [7, -5], [9, -5], [9, 6], [1, 6]], np.float32)
    out = clip_polygon(u, 10, 10)
    assert out[:, 1].min() == 0.0 and out[:, 0].min() == 1.0 and out[:, 0].max() == 9.0
    assert len(clip_polygon(np.array([[20, 20], [30, 20], [25, 30]]), 10, 10)) == 0


def test_clip_segments() -> None:
    seg = np.array([[-10, 5, 10, 5], [-5, -5, -1, -1], [2, 2, 8, 8]], np.float32)
    out = clip_segments(seg, 6, 10)
    np.testing.assert_allclose(out, [[0, 5, 6, 5], [2, 2, 6, 6]], atol=1e-5)
