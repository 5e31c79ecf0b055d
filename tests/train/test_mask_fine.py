"""The mask predictor's stride-4 path (model.mask_fine, train/model/mask_fine.py): it starts as
the model without it, loads that model's ONNX file, exports, and trains only the masks."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import torch

from edge.inference import InferenceEngine
from export.pipeline import export_model
from train.model.backbones import FINE
from train.model.builders import build_model
from train.model.config import ConfigError, ModelConfig
from train.model.weights import InitWeightsError, load_initial_weights
from train.training.config import RunConfig, StageConfig
from train.training.step import forward_losses, make_optimizer, set_trainable

FINE_PREFIX = "roi_heads.mask_fine."


def _cfg(norm: str = "frozen", *, mask_fine: bool = False) -> RunConfig:
    from helpers.tiny_model import tiny_config

    cfg = tiny_config(
        input_width_px=192,
        input_height_px=128,
        detections_per_img=5,
        box_score_thresh=0.0,
        centre_head=True,
        centre_map=True,
    )
    return dataclasses.replace(
        cfg,
        model=dataclasses.replace(
            cfg.model, backbone="efficientnet_lite0_fpn_s16_d8", norm=norm, mask_fine=mask_fine
        ),
    )


def _write(model: torch.nn.Module, cfg: RunConfig, out: Path) -> Path:
    export_model(
        model=model.eval(),
        config=cfg,
        config_dict=cfg.to_dict(),
        out=out,
        evaluation={},
        code_version="test",
        score_threshold=0.0,
    )
    return out


def _perturbed(cfg: RunConfig, seed: int) -> torch.nn.Module:
    torch.manual_seed(seed)
    model = build_model(cfg.model).eval()
    with torch.no_grad():  # no two tensors alike, as in a trained model
        for p in model.parameters():
            p.add_(torch.randn_like(p) * 0.01)
    return model


def _target() -> dict[str, torch.Tensor]:
    nspm = torch.zeros(2, 128, 192)
    nspm[0, 40:60, 30:70] = 1.0
    nspm[1, 20:40, 100:150] = 0.8
    return {
        "boxes": torch.tensor([[20.0, 20.0, 80.0, 90.0], [90.0, 10.0, 160.0, 60.0]]),
        "labels": torch.ones(2, dtype=torch.int64),
        "has_mask": torch.tensor(True),
        "nspm": nspm,
        "centres": torch.tensor([[50.0, 55.0], [125.0, 35.0]]),
    }


def test_a_model_with_the_path_loads_a_file_without_it_and_exports_the_same_outputs(tmp_path: Path) -> None:
    torch.set_num_threads(1)
    plain = _cfg("batch")  # trained with BatchNorm, exported folded (test_from_onnx.py)
    original = _write(_perturbed(plain, seed=0), plain, tmp_path / "plain.onnx")
    fine_cfg = _cfg(mask_fine=True)
    model = build_model(fine_cfg.model)
    with pytest.raises(InitWeightsError, match=r"roi_heads\.mask_fine\.pw\.weight"):
        load_initial_weights(model, original)
    report = load_initial_weights(model, original, ignore_prefixes=(FINE_PREFIX,))
    assert sorted(report.missing_allowed) == [
        f"{FINE_PREFIX}{n}" for n in ("dw.bias", "dw.weight", "pw.bias", "pw.weight")
    ]
    again = _write(model, fine_cfg, tmp_path / "fine.onnx")
    x = np.random.default_rng(1).random((1, 3, 128, 192), dtype=np.float32)
    out_a = InferenceEngine(model_path=original, threads=1).run(x)
    out_b = InferenceEngine(model_path=again, threads=1).run(x)
    assert len(out_a["boxes"]) == 5
    for name in ("boxes", "scores", "mask_probs", "centres", "centre_map"):
        np.testing.assert_allclose(out_b[name], out_a[name], rtol=1e-4, atol=1e-4, err_msg=name)
    # The path is in the graph all the same: its weights, once learnt, change the masks alone.
    with torch.no_grad():
        model.roi_heads.mask_fine.pw.weight.normal_(0.0, 0.5)
    learnt = _write(model, fine_cfg, tmp_path / "learnt.onnx")
    out_c = InferenceEngine(model_path=learnt, threads=1).run(x)
    for name in ("boxes", "scores", "centres", "centre_map"):
        np.testing.assert_allclose(out_c[name], out_a[name], rtol=1e-4, atol=1e-4, err_msg=name)
    assert float(np.abs(out_c["mask_probs"] - out_a["mask_probs"]).max()) > 1e-2


def test_the_backbone_hands_on_the_raw_stride_4_block() -> None:
    model = build_model(_cfg(mask_fine=True).model).eval()
    with torch.no_grad():
        feats = model.backbone(torch.zeros(1, 3, 128, 192))
    assert feats[FINE].shape == (1, 24, 32, 48)  # EfficientNet-Lite0's block 2: 24 channels at stride 4
    assert FINE not in model.rpn.levels


def test_a_mask_only_stage_moves_the_masks_and_nothing_else() -> None:
    torch.set_num_threads(1)
    cfg = _cfg(mask_fine=True)
    model = _perturbed(cfg, seed=2)
    with torch.no_grad():
        for p in model.roi_heads.mask_fine.pw.parameters():
            p.zero_()  # as built: the path starts at zero
    stage = StageConfig(
        name="fine",
        train_json=("unused.json",),
        lr=1e-2,
        train_parts=("mask_head",),
        lr_mult_by_prefix={"roi_heads.mask_head": 0.0, "roi_heads.centre_": 0.0},
    )
    set_trainable(model, stage.train_parts)
    opt, _ = make_optimizer(model, stage, total_steps=10)
    before = {k: v.clone() for k, v in model.state_dict().items()}
    model.train()
    for _ in range(3):
        total, logged = forward_losses(
            model,
            [torch.rand(3, 128, 192)],
            [_target()],
            parts=stage.train_parts,
            device="cpu",
            amp_dtype=None,
        )
        assert logged["loss_mask"] > 0
        opt.zero_grad()
        total.backward()
        opt.step()
    after = model.state_dict()
    moved = {k for k in before if not torch.equal(before[k], after[k])}
    assert moved, "nothing trained"
    assert all(k.startswith(("roi_heads.mask_predictor.", FINE_PREFIX)) for k in moved), sorted(moved)
    assert f"{FINE_PREFIX}pw.weight" in moved and f"{FINE_PREFIX}dw.weight" in moved
    assert "roi_heads.mask_predictor.mask_fcn_logits.weight" in moved


def test_the_path_needs_the_detail_backbone_and_a_mask_branch() -> None:
    with pytest.raises(ConfigError, match=r"mask_fine.*efficientnet_lite0_fpn_s16_d8"):
        ModelConfig(mask_fine=True, backbone="efficientnet_lite0_fpn_s16")
    with pytest.raises(ConfigError, match=r"mask_fine.*mask_rcnn"):
        ModelConfig(mask_fine=True, backbone="efficientnet_lite0_fpn_s16_d8", architecture="faster_rcnn")
    cfg = ModelConfig.from_table({"mask_fine": True, "backbone": "efficientnet_lite0_fpn_s16_d8"})
    assert cfg.mask_fine
