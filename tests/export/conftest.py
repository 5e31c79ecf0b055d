"""A tiny randomly initialised edge-architecture model (MobileNetV3-FPN, 128×128) for the export tests."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import pytest
import torch
from helpers.tiny_model import tiny_config as tiny_helper_config

from train.model.builders import build_model
from train.training.config import RunConfig


@dataclass(frozen=True)
class Tiny:
    model: Any
    config: RunConfig
    config_dict: dict[str, Any]


def tiny_config() -> RunConfig:
    """configs/tiny_test.toml with the cart's backbone, narrower, and a mask-IoU suppression set."""
    return tiny_helper_config(detections_per_img=10, mask_nms_thresh=0.5)


def tiny_model(seed: int = 0) -> Tiny:
    torch.set_num_threads(1)  # two OpenMP threads on a shared 2-core machine: 30x slower
    torch.manual_seed(seed)
    cfg = tiny_config()
    return Tiny(model=build_model(cfg.model).eval(), config=cfg, config_dict=cfg.to_dict())


@pytest.fixture(scope="session")
def make_tiny() -> Callable[[int], Tiny]:
    """A fresh tiny model per call (seeded): for tests that change its weights or parts."""
    return tiny_model


@pytest.fixture(scope="session")
def tiny_cfg() -> RunConfig:
    return tiny_config()


@pytest.fixture(scope="session")
def tiny() -> Tiny:
    return tiny_model()


@pytest.fixture(scope="session")
def exported(tiny: Tiny, tmp_path_factory: pytest.TempPathFactory) -> Any:
    from export.pipeline import export_model

    out = tmp_path_factory.mktemp("export") / "tiny.onnx"
    return export_model(
        model=tiny.model,
        config=tiny.config,
        config_dict=tiny.config_dict,
        out=out,
        evaluation={"recall": 0.76, "precision": 0.9, "score_threshold": 0.4},
        code_version="test",
    )
