"""What the edge refuses (edge.inference.InferenceEngine) and what the export refuses."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np
import onnx
import pytest
import torch
from torch import nn

from edge.inference import InferenceEngine, ModelError
from export.metadata import write_metadata
from export.onnx_export import ExportError, export_onnx
from export.parity import ParityError
from export.pipeline import export_model
from export.scenes import turf_frame


def test_wrong_metadata_is_refused(exported: Any, tmp_path: Path) -> None:
    meta = exported.contract.to_metadata()
    lacking = tmp_path / "lacking.onnx"
    lacking.write_bytes(exported.path.read_bytes())
    write_metadata(lacking, {k: v for k, v in meta.items() if k != "nutsedge.sigma_px"})
    with pytest.raises(ModelError, match=r"metadata lacks nutsedge\.sigma_px"):
        InferenceEngine(model_path=lacking)

    wrong_size = tmp_path / "wrong_size.onnx"
    wrong_size.write_bytes(exported.path.read_bytes())
    write_metadata(wrong_size, meta | {"nutsedge.input_hw": "[427, 640]"})
    with pytest.raises(ModelError, match=r"does not match metadata input_hw \[427, 640\]"):
        InferenceEngine(model_path=wrong_size)

    future = tmp_path / "future.onnx"
    future.write_bytes(exported.path.read_bytes())
    write_metadata(future, meta | {"nutsedge.contract": "99"})
    with pytest.raises(ModelError, match="contract v99"):
        InferenceEngine(model_path=future)


def test_truncated_file_is_refused(exported: Any, tmp_path: Path) -> None:
    data = exported.path.read_bytes()
    cut = tmp_path / "cut.onnx"
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(ModelError, match="not a loadable ONNX model"):
        InferenceEngine(model_path=cut)


def test_non_onnx_file_is_refused(tmp_path: Path) -> None:
    text = tmp_path / "notes.onnx"
    text.write_text("this is a text file, not a model\n")
    with pytest.raises(ModelError, match="not a loadable ONNX model"):
        InferenceEngine(model_path=text)
    with pytest.raises(ModelError, match="no such model file"):
        InferenceEngine(model_path=tmp_path / "absent.onnx")


def test_a_frame_with_no_plants_returns_no_instances(tmp_path: Path, make_tiny: Any) -> None:
    """A model whose classifier scores turf below the in-graph threshold gives empty outputs, and the
    edge returns no instances. (Random weights do not know turf: the classifier's bias is set so every
    RoI is background, which exercises the zero-detection path through the graph and the engine.)"""
    tiny = make_tiny(1)
    with torch.no_grad():
        tiny.model.roi_heads.box_predictor.cls_score.bias.copy_(torch.tensor([8.0, -8.0]))
    result = export_model(
        model=tiny.model, config=tiny.config, config_dict=tiny.config_dict, out=tmp_path / "empty.onnx"
    )
    assert result.parity.ok and all(f.n_torch == f.n_onnx == 0 for f in result.parity.frames)
    engine = InferenceEngine(model_path=result.path, threads=1, score_threshold=0.0)
    frame = turf_frame((320, 480), seed=3).rgb  # a larger frame: the engine resizes it
    out = engine.session.run(None, {"image": engine.preprocess(frame)})
    assert [o.shape[0] for o in out] == [0, 0, 0, 0]
    assert out[3].shape[1:] == (1, 28, 28)
    assert engine.infer(frame).instances == ()


class _Eigh(nn.Module):
    def forward(self, x: torch.Tensor) -> torch.Tensor:
        sym = x[0, 0] @ x[0, 0].T
        return torch.linalg.eigh(sym)[0]


def test_unexportable_operator_is_named(tmp_path: Path) -> None:
    with pytest.raises(ExportError, match="linalg_eigh") as info:
        export_onnx(_Eigh(), tmp_path / "eigh.onnx", input_hw=(16, 16), output_names=["boxes"])
    assert info.value.operator is not None and "linalg_eigh" in info.value.operator
    assert not (tmp_path / "eigh.onnx").exists()


class _TraceDivergent(nn.Module):
    """A box predictor that computes something else while being exported (as torchvision's
    ``torch.onnx.is_in_onnx_export()`` branches do): the graph then disagrees with eager torch,
    which is what parity must catch."""

    def __init__(self, inner: nn.Module) -> None:
        super().__init__()
        self.inner = inner

    def forward(self, x: torch.Tensor) -> Any:
        logits, deltas = self.inner(x)
        if torch.onnx.is_in_onnx_export():
            return logits, deltas
        return logits + torch.tensor([0.0, 0.5]), deltas


def test_parity_failure_fails_the_export_and_keeps_the_file_aside(tmp_path: Path, make_tiny: Any) -> None:
    tiny = make_tiny(2)
    tiny.model.roi_heads.box_predictor = _TraceDivergent(tiny.model.roi_heads.box_predictor)
    out = tmp_path / "divergent.onnx"
    with pytest.raises(ParityError, match="onnxruntime disagrees with torch") as info:
        export_model(model=tiny.model, config=tiny.config, config_dict=tiny.config_dict, out=out)
    assert "FAIL" in str(info.value)
    assert not out.exists()
    assert (tmp_path / "divergent.failed.onnx").is_file()
    assert not (tmp_path / "divergent.partial.onnx").exists()
    onnx.checker.check_model(str(tmp_path / "divergent.failed.onnx"))


def test_box_only_model_exports_without_mask_probs(tmp_path: Path, make_tiny: Any) -> None:
    tiny = make_tiny(3)
    cfg = dataclasses.replace(
        tiny.config, model=dataclasses.replace(tiny.config.model, architecture="faster_rcnn")
    )
    from train.model.builders import build_model

    torch.manual_seed(3)
    model = build_model(cfg.model).eval()
    result = export_model(model=model, config=cfg, config_dict=cfg.to_dict(), out=tmp_path / "boxes.onnx")
    assert result.parity.ok, result.parity.summary()
    engine = InferenceEngine(model_path=result.path, threads=1, score_threshold=0.0)
    assert not engine.has_masks
    assert all(i.prob_box.size == 0 for i in engine.infer(np.zeros((128, 128, 3), np.uint8)).instances)
