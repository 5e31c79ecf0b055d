"""``nutsedge eval`` scores a centre-head model by the edge's spray point (``centre_source``), and
breaks the centre error down by how each true plant stands."""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from edge.inference import SHIPPED_MODEL, InferenceEngine
from train.coco import load_coco
from train.evaluate import CENTRE_GROUPS, evaluate, format_table, plant_groups
from train.metrics import EvalParams


@pytest.fixture(scope="module")
def small_set(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from helpers.small_set import small_synth_set

    root = tmp_path_factory.mktemp("eval-centres")
    return small_synth_set(
        root, n_images=4, size_wh=(600, 400), density_per_mpx=(20, 30), n_templates=4, patch_px=240
    )


def test_the_mean_is_halfway_between_the_heads_and_the_decoders_centre(small_set: Path) -> None:
    engine = InferenceEngine(model_path=SHIPPED_MODEL, threads=1)
    centres = {}
    for source in ("mean", "model", "decoder"):
        result = evaluate(engine.infer, small_set, params=EvalParams(centre_source=source))
        centres[source] = [
            (m.decoded.centre_px, m.decoded.centre_method) for _, _, models in result.inputs for m in models
        ]
    both = [
        (mean, head, dec)
        for mean, head, dec in zip(centres["mean"], centres["model"], centres["decoder"], strict=True)
        if dec[1] not in ("head", "none")  # the decoder found a centre of its own
    ]
    assert both, "no detection with both centres on the test images"
    for (mean_px, mean_how), (head_px, head_how), (dec_px, _) in both:
        assert head_how == "head" and mean_how == "mean"
        assert mean_px == pytest.approx(((head_px[0] + dec_px[0]) / 2, (head_px[1] + dec_px[1]) / 2))
        assert head_px != pytest.approx(dec_px)


def test_the_peak_source_scores_the_centre_map_peak_each_detection_holds(small_set: Path) -> None:
    from edge.targets import claimed_peaks_px
    from train.materials.library import read_rgb

    engine = InferenceEngine(model_path=SHIPPED_MODEL, threads=1)
    assert engine.centre_map is not None, "the shipped model has a centre map"
    at_peak = evaluate(
        engine.infer, small_set, params=EvalParams(centre_source="peak", peak_weight=1.0, peak_blend="mean")
    )
    blend = evaluate(
        engine.infer, small_set, params=EvalParams(centre_source="peak", peak_weight=0.75, peak_blend="mean")
    )
    mean = evaluate(engine.infer, small_set, params=EvalParams(centre_source="mean"))
    held = 0
    for (path, _, models), (_, _, blends), (_, _, means) in zip(
        at_peak.inputs, blend.inputs, mean.inputs, strict=True
    ):
        res = engine.infer(read_rgb(path))
        peaks = claimed_peaks_px([i.box_xyxy_px for i in res.instances], res.peaks_uv_px)
        assert len(peaks) == len(models) == len(blends) == len(means)
        for m, b, a, peak in zip(models, blends, means, peaks, strict=True):
            if peak is None:
                assert m.decoded.centre_method != "peak"  # no peak held: the mean (or the head)
                assert m.decoded.centre_px == a.decoded.centre_px
            else:
                held += 1
                assert m.decoded.centre_method == "peak" and m.decoded.centre_px == pytest.approx(peak)
                mean_px = np.array(a.decoded.centre_px)
                assert b.decoded.centre_px == pytest.approx(tuple(0.75 * np.array(peak) + 0.25 * mean_px))
    assert held > 0, "no detection held a peak on the test images"


def test_the_peak_blended_with_the_head_scores_the_heads_point_where_no_peak_is_held(small_set: Path) -> None:
    engine = InferenceEngine(model_path=SHIPPED_MODEL, threads=1)
    blend = evaluate(
        engine.infer, small_set, params=EvalParams(centre_source="peak", peak_weight=0.75, peak_blend="model")
    )
    at_peak = evaluate(engine.infer, small_set, params=EvalParams(centre_source="peak", peak_weight=1.0))
    head = evaluate(engine.infer, small_set, params=EvalParams(centre_source="model"))
    held = 0
    for (_, _, blends), (_, _, peaks), (_, _, heads) in zip(
        blend.inputs, at_peak.inputs, head.inputs, strict=True
    ):
        for b, p, h in zip(blends, peaks, heads, strict=True):
            if p.decoded.centre_method == "peak":
                held += 1
                want = 0.75 * np.array(p.decoded.centre_px) + 0.25 * np.array(h.decoded.centre_px)
                assert b.decoded.centre_px == pytest.approx(tuple(want))
            else:
                assert b.decoded.centre_px == h.decoded.centre_px and b.decoded.centre_method == "head"
    assert held > 0


def test_plant_groups_tell_cut_crowded_and_isolated_plants_apart() -> None:
    boxes = np.array(
        [
            [0.0, 50.0, 80.0, 120.0],  # reaches the left border: cut
            [200.0, 200.0, 300.0, 300.0],  # overlaps the next: crowded
            [290.0, 250.0, 380.0, 340.0],  # crowded
            [450.0, 20.0, 520.0, 90.0],  # alone, whole: isolated
            [500.0, 300.0, 599.5, 390.0],  # within 1 px of the right border (600 wide): cut
        ]
    )
    assert plant_groups(boxes, 600, 400) == ["cut", "crowded", "crowded", "isolated", "cut"]
    # Touching corners do not overlap; a plant cut by the border is cut even when crowded.
    assert plant_groups(np.array([[10.0, 10.0, 50.0, 50.0], [50.0, 50.0, 90.0, 90.0]]), 600, 400) == [
        "isolated",
        "isolated",
    ]
    assert plant_groups(np.array([[0.0, 10.0, 60.0, 60.0], [40.0, 20.0, 100.0, 80.0]]), 600, 400) == [
        "cut",
        "crowded",
    ]
    assert plant_groups(np.zeros((0, 4)), 600, 400) == []


def test_the_centre_error_is_broken_down_by_how_each_plant_stands(small_set: Path) -> None:
    engine = InferenceEngine(model_path=SHIPPED_MODEL, threads=1)
    table = evaluate(engine.infer, small_set).table
    ce = table["centre_error_px"]
    groups = ce["by_group"]
    assert set(groups) == set(CENTRE_GROUPS)
    assert sum(g["n"] for g in groups.values()) == ce["n"] > 0
    # No group holds more plants found than the set has plants standing so.
    standing = Counter(
        g
        for rec in load_coco(small_set)
        for g in plant_groups(
            np.array([i.box_xyxy_px for i in rec.instances]).reshape(-1, 4), rec.width, rec.height
        )
    )
    assert all(groups[g]["n"] <= standing[g] for g in CENTRE_GROUPS), (groups, standing)
    assert any(g["n"] > 0 for name, g in groups.items() if name != "isolated")  # 20-30 plants per MP crowd
    for g in groups.values():
        assert (g["p50"] is None) == (g["n"] == 0)
    assert "crowded" in format_table(table)
