"""One export: wrap, trace to ONNX, check the graph, write the contract, prove parity.

The file is written to ``OUT.partial.onnx`` first and renamed to ``OUT`` only when parity holds;
a failed parity leaves ``OUT.failed.onnx`` (for inspection) and raises :class:`ParityError`.
The parity check loads the file through the edge's own loader (edge.inference.InferenceEngine,
the same session options the cart uses), so a file that passes is a file the cart accepts.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from edge.inference import InferenceEngine
from edge.model_contract import INPUT_NAME, ModelContract
from export.graph_passes import fold_pads_into_convs
from export.metadata import DEFAULT_FRAME_WIDTH_PX, build_contract, write_metadata
from export.onnx_export import OPSET, ExportError, export_onnx, resize_nodes_on_input_path
from export.parity import FP16_STORAGE, Outputs, ParityError, ParityReport, check_parity
from export.scenes import Frame, parity_frames
from export.wrapper import EdgeExportModule
from train.training.config import RunConfig


@dataclass(frozen=True, kw_only=True)
class ExportResult:
    path: Path
    contract: ModelContract
    parity: ParityReport
    export_s: float
    parity_s: float


def torch_runner(module: EdgeExportModule) -> Any:
    """float32 [1, 3, H, W] -> outputs by name, torch eager (no grad)."""
    names = module.output_names

    def run(x: np.ndarray) -> Outputs:
        with torch.no_grad():
            out = module(torch.from_numpy(x))
        return {n: t.numpy() for n, t in zip(names, out, strict=True)}

    return run


def onnx_runner(engine: InferenceEngine, names: Sequence[str]) -> Any:
    """float32 [1, 3, H, W] -> outputs by name, through the edge engine's session."""

    def run(x: np.ndarray) -> Outputs:
        return dict(zip(names, engine.session.run(list(names), {INPUT_NAME: x}), strict=True))

    return run


def _failed_path(out: Path) -> Path:
    return out.with_name(out.name.removesuffix(".onnx") + ".failed.onnx")


def export_model(
    *,
    model: Any,
    config: RunConfig,
    config_dict: dict[str, Any],
    out: Path,
    evaluation: dict[str, Any] | None = None,
    score_threshold: float | None = None,
    frame_width_px: int = DEFAULT_FRAME_WIDTH_PX,
    code_version: str = "unknown",
    frames: Sequence[Frame] | None = None,
    opset: int = OPSET,
    parity_threads: int = 1,
    fp16_weights: bool = False,
    extra_metadata: dict[str, str] | None = None,
) -> ExportResult:
    """Export ``model`` (trained with ``config``) to ``out`` and check it; see the module docstring.

    fp16_weights: store the large weights as fp16 (half the file, same fp32 compute,
    export.speedups.fp16_weights); the parity check then runs on that file.
    extra_metadata: more ``metadata_props`` (e.g. ``nutsedge.trained_input_hw``).
    """
    import onnx

    hw = (config.model.input_height_px, config.model.input_width_px)
    module = EdgeExportModule(model=model, input_hw=hw).eval()
    out.parent.mkdir(parents=True, exist_ok=True)
    partial = out.with_name(out.name.removesuffix(".onnx") + ".partial.onnx")
    t0 = time.perf_counter()
    try:
        export_onnx(module, partial, input_hw=hw, output_names=module.output_names, opset=opset)
        graph = onnx.load(str(partial))
        if fold_pads_into_convs(graph):
            onnx.save(graph, str(partial))
        resizes = resize_nodes_on_input_path(graph)
        if resizes:
            raise ExportError(
                f"the graph resizes its input ({', '.join(resizes)}); the resize belongs outside the "
                "model (DESIGN.md: 427x640 became 426x639)",
                operator="Resize",
            )
        contract = build_contract(
            config=config,
            config_dict=config_dict,
            opset=opset,
            evaluation=evaluation or {},
            score_threshold=score_threshold,
            frame_width_px=frame_width_px,
            extra={
                "nutsedge.code_version": code_version,
                "nutsedge.torch_version": torch.__version__,
                "nutsedge.weights_storage": "fp16" if fp16_weights else "fp32",
                **(extra_metadata or {}),
            },
        )
        write_metadata(partial, contract.to_metadata())
    except BaseException:
        partial.unlink(missing_ok=True)
        raise
    t1 = time.perf_counter()
    engine = InferenceEngine(model_path=partial, threads=parity_threads)
    report = check_parity(
        frames if frames is not None else parity_frames(hw),
        torch_run=torch_runner(module),
        onnx_run=onnx_runner(engine, module.output_names),
        score_thresh=float(module.roi_heads.score_thresh),
    )
    if not report.ok:
        failed = _failed_path(out)
        os.replace(partial, failed)
        raise ParityError(
            f"onnxruntime disagrees with torch; the file was kept as {failed} for inspection:\n"
            + report.summary()
        )
    meta = contract.to_metadata()
    meta["nutsedge.parity"] = json.dumps(report.to_dict())
    if fp16_weights:
        # Two steps: torch == the float32 file (exact, above), then the float32 file ~ the same
        # file with fp16 weights, within the looser tolerances the weight rounding needs.
        from export.speedups import fp16_weights as to_fp16

        half = out.with_name(out.name.removesuffix(".onnx") + ".fp16.partial.onnx")
        to_fp16(partial, half)
        engine16 = InferenceEngine(model_path=half, threads=parity_threads)
        report16 = check_parity(
            frames if frames is not None else parity_frames(hw),
            torch_run=onnx_runner(engine, module.output_names),
            onnx_run=onnx_runner(engine16, module.output_names),
            score_thresh=float(module.roi_heads.score_thresh),
            tol=FP16_STORAGE,
        )
        del engine16
        if not report16.ok:
            failed = _failed_path(out)
            os.replace(half, failed)
            partial.unlink(missing_ok=True)
            raise ParityError(
                f"fp16 weight storage drifts too far from float32; kept as {failed}:\n" + report16.summary()
            )
        os.replace(half, partial)
        meta["nutsedge.parity_fp16_storage"] = json.dumps(report16.to_dict())
    t2 = time.perf_counter()
    del engine
    write_metadata(partial, meta)
    os.replace(partial, out)
    return ExportResult(path=out, contract=contract, parity=report, export_s=t1 - t0, parity_s=t2 - t1)
