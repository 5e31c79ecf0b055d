"""torch -> ONNX with the legacy (TorchScript) exporter at a fixed input size.

The legacy exporter is the one that handles torchvision detection models (its NMS and RoIAlign
symbolics); torch 2.14 defaults to ``dynamo=True``, so ``dynamo=False`` is passed explicitly.
The dynamo exporter would need NMS without data-dependent branches (DESIGN.md).
"""

from __future__ import annotations

import contextlib
import re
import warnings
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import torch
from torch import nn

from edge.model_contract import INPUT_NAME

OPSET = 17
"""ONNX opset of every export (NonMaxSuppression and RoiAlign need >= 11; 17 runs on onnxruntime >= 1.11)."""

_OPERATOR_PATTERNS = (
    re.compile(r"operator '([^']+)'"),
    re.compile(r"operator ([A-Za-z_]+::[A-Za-z0-9_.]+)"),
    re.compile(r"\b((?:aten|prim|torchvision|onnx)::[A-Za-z0-9_.]+)"),
)


class ExportError(RuntimeError):
    """torch.onnx.export failed; ``operator`` names the op it could not export where known."""

    def __init__(self, message: str, *, operator: str | None = None) -> None:
        super().__init__(message)
        self.operator = operator


def operator_from_exception(exc: BaseException) -> str | None:
    """The operator an exporter exception names (``aten::linalg_eigh``), or None."""
    text = f"{exc}"
    for pattern in _OPERATOR_PATTERNS:
        m = pattern.search(text)
        if m:
            return m.group(1)
    return None


def gather_merge_levels(levels: torch.Tensor, unmerged_results: list[torch.Tensor]) -> torch.Tensor:
    """torchvision's ``_onnx_merge_levels`` (one RoIAlign result per FPN level back into RoI order)
    as Concat + Gather: its ScatterElements over [N, C, 7, 7] indices cost ~6 % of the edge
    model's onnxruntime time here. The inverse permutation is one 1-D scatter of N indices."""
    order = torch.cat([torch.where(levels == level)[0] for level in range(len(unmerged_results))])
    inverse = torch.zeros_like(order).scatter(0, order, torch.arange(order.numel(), device=order.device))
    return torch.cat(unmerged_results, 0).index_select(0, inverse)


@contextlib.contextmanager
def _merge_levels_by_gather() -> Iterator[None]:
    from torchvision.ops import poolers

    original = poolers._onnx_merge_levels
    poolers._onnx_merge_levels = gather_merge_levels
    try:
        yield
    finally:
        poolers._onnx_merge_levels = original


def export_onnx(
    module: nn.Module,
    path: Path,
    *,
    input_hw: tuple[int, int],
    output_names: Sequence[str],
    opset: int = OPSET,
) -> None:
    """Trace ``module`` on a [1, 3, H, W] input and write ``path``; N (the detections) is dynamic.

    Raises :class:`ExportError` naming the operator when the model cannot be exported.
    """
    h, w = input_hw
    example = torch.rand(1, 3, h, w, generator=torch.Generator().manual_seed(0))
    module.eval()
    # One row per detection, except the whole-image centre map (fixed [1, h, w]).
    dynamic: dict[str, Any] = {name: {0: "detections"} for name in output_names if name != "centre_map"}
    try:
        with torch.no_grad(), warnings.catch_warnings(), _merge_levels_by_gather():
            warnings.simplefilter("ignore")  # tracer warnings about shapes as constants: intended here
            torch.onnx.export(
                module,
                (example,),
                str(path),
                dynamo=False,
                opset_version=opset,
                input_names=[INPUT_NAME],
                output_names=list(output_names),
                dynamic_axes=dynamic,
                do_constant_folding=True,
            )
    except Exception as exc:  # the exporters raise many types; all mean "this model does not export"
        op = operator_from_exception(exc)
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        what = f"operator {op}" if op else "an unsupported construct"
        raise ExportError(
            f"ONNX export (opset {opset}, legacy exporter) failed on {what} in {type(module).__name__}: "
            f"{first}. Replace that operator in the backbone/head (or give it a symbolic), or choose "
            "another model.backbone",
            operator=op,
        ) from exc


def resize_nodes_on_input_path(model: Any, input_name: str = INPUT_NAME) -> list[str]:
    """Names of Resize nodes reached from ``input_name`` before the first Conv (must be none).

    model: an ``onnx.ModelProto``. An in-graph resize of the input is the trap DESIGN.md measured
    (427×640 became 426×639); FPN upsampling after the first convolution is legitimate.
    """
    consumers: dict[str, list[Any]] = {}
    for node in model.graph.node:
        for name in node.input:
            consumers.setdefault(name, []).append(node)
    found: list[str] = []
    frontier = [input_name]
    seen: set[str] = set()
    while frontier:
        tensor = frontier.pop()
        for node in consumers.get(tensor, []):
            key = node.name or str(id(node))
            if key in seen:
                continue
            seen.add(key)
            if node.op_type == "Resize":
                found.append(node.name)
            if node.op_type in ("Conv", "ConvTranspose"):
                continue
            frontier.extend(node.output)
    return found
