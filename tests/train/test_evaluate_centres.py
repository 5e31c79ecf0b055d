"""``nutsedge eval`` scores a centre-head model by the edge's spray point (``centre_source``)."""

from __future__ import annotations

from pathlib import Path

import pytest

from edge.inference import SHIPPED_MODEL, InferenceEngine
from train.evaluate import evaluate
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
