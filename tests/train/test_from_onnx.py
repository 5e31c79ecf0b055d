"""Training can start from an exported ONNX file: its weights, BatchNorm folded, come back exactly."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from edge.inference import InferenceEngine
from train.model.builders import build_model
from train.model.weights import InitWeightsError, load_initial_weights
from train.training.config import RunConfig


def _cfg(backbone: str = "mobilenet_v3_large_fpn", norm: str = "batch", **changes: Any) -> RunConfig:
    """The tiny test model (tests/helpers/tiny_model.py) with ``backbone`` and ``norm``."""
    from helpers.tiny_model import tiny_config

    cfg = tiny_config(input_width_px=192, input_height_px=128, **changes)
    return dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, backbone=backbone, norm=norm))


def _export(cfg: RunConfig, out: Path, *, seed: int) -> Path:
    torch.manual_seed(seed)
    model = build_model(cfg.model).eval()
    with torch.no_grad():
        # No two tensors alike, as in a trained model (the exporter stores equal tensors once,
        # under one name: the zero biases of a fresh model), and BatchNorm statistics far from the
        # identity, so that folding shows.
        for p in model.parameters():
            p.add_(torch.randn_like(p) * 0.01)
        for m in model.modules():
            if isinstance(m, torch.nn.BatchNorm2d):
                m.running_mean.normal_(0.0, 0.3)
                m.running_var.uniform_(0.5, 2.0)
                m.weight.uniform_(0.5, 1.5)
                m.bias.normal_(0.0, 0.2)
    return _write(model, cfg, out)


def _write(model: torch.nn.Module, cfg: RunConfig, out: Path) -> Path:
    from helpers.tiny_model import write_onnx

    return write_onnx(model, cfg, out)


@pytest.mark.parametrize(
    "backbone", ["efficientnet_lite0_fpn_s16", "efficientnet_lite0_fpn_s16_d8", "mobilenet_v3_large_fpn"]
)
def test_weights_recovered_from_onnx_export_to_the_same_outputs(tmp_path: Path, backbone: str) -> None:
    torch.set_num_threads(1)
    with_map = backbone.endswith("_d8")  # the centre map needs the detail map
    cfg = _cfg(backbone, detections_per_img=5, box_score_thresh=0.0, centre_head=True, centre_map=with_map)
    original = _export(cfg, tmp_path / "original.onnx", seed=0)
    frozen = dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, norm="frozen"))
    model = build_model(frozen.model)
    report = load_initial_weights(model, original)
    assert len(report.loaded) == len([k for k in model.state_dict() if not k.endswith("num_batches_tracked")])
    again = _write(model, frozen, tmp_path / "again.onnx")
    a, b = InferenceEngine(model_path=original, threads=1), InferenceEngine(model_path=again, threads=1)
    x = np.random.default_rng(1).random((1, 3, 128, 192), dtype=np.float32)
    out_a, out_b = a.run(x), b.run(x)
    assert len(out_a["boxes"]) == 5
    names = ("boxes", "scores", "mask_probs", "centres") + (("centre_map",) if with_map else ())
    assert ("centre_map" in out_a) == with_map
    for name in names:
        np.testing.assert_allclose(out_b[name], out_a[name], rtol=1e-4, atol=1e-4, err_msg=name)
    # The frozen norms were exported folded into their convolutions again: the same graph.
    import onnx

    ops = [sorted(n.op_type for n in onnx.load(str(f)).graph.node) for f in (original, again)]
    assert ops[0] == ops[1]


def test_an_onnx_file_needs_frozen_batchnorm(tmp_path: Path) -> None:
    cfg = _cfg()
    original = _export(cfg, tmp_path / "original.onnx", seed=0)
    with pytest.raises(InitWeightsError, match='norm = "frozen"'):
        load_initial_weights(build_model(cfg.model), original)


def test_an_onnx_file_of_another_architecture_is_refused(tmp_path: Path) -> None:
    original = _export(_cfg(), tmp_path / "original.onnx", seed=0)
    other = _cfg("efficientnet_lite0_fpn_s16", norm="frozen")
    with pytest.raises(InitWeightsError, match=r"original\.onnx"):
        load_initial_weights(build_model(other.model), original)


def test_layers_new_to_the_model_stay_as_built_when_listed_in_ignore_prefixes(tmp_path: Path) -> None:
    # A file without the centre map (v7-like) into a model with one (stage 13's start, from ONNX).
    plain = _cfg(
        "efficientnet_lite0_fpn_s16_d8", detections_per_img=5, box_score_thresh=0.0, centre_head=True
    )
    original = _export(plain, tmp_path / "plain.onnx", seed=0)
    with_map = _cfg(
        "efficientnet_lite0_fpn_s16_d8",
        norm="frozen",
        detections_per_img=5,
        box_score_thresh=0.0,
        centre_head=True,
        centre_map=True,
    )
    model = build_model(with_map.model)
    with pytest.raises(InitWeightsError, match=r"no tensor for roi_heads\.centre_map_head\."):
        load_initial_weights(model, original)
    built = {
        k: v.clone() for k, v in model.state_dict().items() if k.startswith("roi_heads.centre_map_head.")
    }
    report = load_initial_weights(model, original, ignore_prefixes=("roi_heads.centre_map_head.",))
    assert sorted(report.missing_allowed) == sorted(built)
    after = model.state_dict()
    assert all(torch.equal(after[k], v) for k, v in built.items())
    assert len(report.loaded) == len(
        [k for k in after if not k.endswith("num_batches_tracked") and k not in built]
    )
