"""configs/tiny_test.toml narrowed to the cart's backbone: the tiny randomly initialised model the
export tests check and the edge tests export (each adds its own ``model_changes``)."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import TYPE_CHECKING, Any

from train.training.config import RunConfig, load_config

if TYPE_CHECKING:
    import torch

REPO = Path(__file__).resolve().parents[2]
TINY_TOML = REPO / "configs" / "tiny_test.toml"


def tiny_config(**model_changes: Any) -> RunConfig:
    """configs/tiny_test.toml with a narrow MobileNetV3-FPN (the cart's backbone), then ``model_changes``."""
    cfg = load_config(TINY_TOML)
    model = dataclasses.replace(
        cfg.model,
        backbone="mobilenet_v3_large_fpn",
        fpn_channels=32,
        box_head_dim=64,
        mask_head_channels=(16, 16),
        mask_predictor_channels=16,
        **model_changes,
    )
    return dataclasses.replace(cfg, model=model)


def write_onnx(model: torch.nn.Module, cfg: RunConfig, out: Path) -> Path:
    """``model`` (eval mode) exported to ``out`` with ``cfg``'s contract, threshold 0, no evaluation."""
    from export.pipeline import export_model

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
