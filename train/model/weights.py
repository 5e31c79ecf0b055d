"""Initial weights from a local file (e.g. a torchvision COCO checkpoint a user copied in).

Nothing is downloaded. Accepted files: a bare ``state_dict``, or a dict with a ``"model"`` key
(our checkpoints, torchvision reference checkpoints), or an ONNX file ``nutsedge export`` wrote
(its weights recovered by train/model/from_onnx.py; needs ``[model] norm = "frozen"``). Keys are matched by name and shape:

- parameters whose shape differs only in the class-specific predictors (COCO's 91 classes against
  our 2) are skipped and stay random (``roi_heads.box_predictor.*``,
  ``roi_heads.mask_predictor.mask_fcn_logits.*``);
- ``num_batches_tracked`` buffers are ignored (COCO checkpoints use frozen BN, which has none);
- anything else that does not fit raises :class:`InitWeightsError` listing the offending keys,
  unless its prefix is in ``ignore_prefixes`` (model keys left random, file keys unused; e.g.
  ``"roi_heads.mask_"`` to start a Mask R-CNN from a Faster R-CNN or the reverse).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import torch
from torch import nn

CLASS_SPECIFIC_PREFIXES = ("roi_heads.box_predictor.", "roi_heads.mask_predictor.mask_fcn_logits.")


class InitWeightsError(ValueError):
    """The weights file is missing, unreadable, or its keys do not fit the configured model."""


@dataclass(frozen=True, kw_only=True)
class LoadReport:
    loaded: tuple[str, ...]
    skipped_class_specific: tuple[str, ...]
    missing_allowed: tuple[str, ...]


def read_state_dict(path: Path) -> dict[str, torch.Tensor]:
    if not path.is_file():
        raise InitWeightsError(f"{path}: no such weights file (nothing is downloaded; copy the file there)")
    try:
        obj = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many types for a corrupt / non-torch file
        raise InitWeightsError(f"{path}: not a torch checkpoint ({type(exc).__name__}: {exc})") from exc
    if isinstance(obj, dict) and isinstance(obj.get("model"), dict):
        obj = obj["model"]
    if not isinstance(obj, dict) or not all(isinstance(v, torch.Tensor) for v in obj.values()):
        raise InitWeightsError(
            f"{path}: expected a state_dict (name -> tensor) or a dict with a 'model' state_dict"
        )
    return {str(k).removeprefix("module."): v for k, v in obj.items()}


def _onnx_state_dict(
    model: nn.Module, path: Path, ignore_prefixes: tuple[str, ...] = ()
) -> dict[str, torch.Tensor]:
    """The weights of an exported ONNX file (train/model/from_onnx.py); its body's BatchNorm is
    folded, so the model must keep its norms frozen (``[model] norm = "frozen"``)."""
    from train.model.from_onnx import OnnxWeightsError, state_dict_from_onnx

    if any(isinstance(m, nn.BatchNorm2d) for m in model.modules()):
        raise InitWeightsError(
            f'{path}: an exported ONNX file holds its BatchNorm folded into the convolutions; set [model] norm = "frozen" '
            "to start from it (trainable BatchNorm would need the statistics the file no longer has)"
        )
    try:
        return state_dict_from_onnx(model, path, allow_missing=ignore_prefixes)
    except OnnxWeightsError as exc:
        raise InitWeightsError(str(exc)) from exc


def _short(keys: Sequence[str], n: int = 8) -> str:
    return ", ".join(keys[:n]) + (f" ... (+{len(keys) - n} more)" if len(keys) > n else "")


def load_initial_weights(
    model: nn.Module, path: str | Path, *, ignore_prefixes: Sequence[str] = ()
) -> LoadReport:
    """Copy the fitting tensors of ``path`` into ``model``; raise InitWeightsError on any misfit."""
    p = Path(path)
    src = _onnx_state_dict(model, p, tuple(ignore_prefixes)) if p.suffix == ".onnx" else read_state_dict(p)
    dst = model.state_dict()
    loaded: list[str] = []
    skipped: list[str] = []
    mismatched: list[str] = []
    for k, v in src.items():
        if k.endswith("num_batches_tracked") or k not in dst:
            continue
        if dst[k].shape == v.shape:
            loaded.append(k)
        elif k.startswith(CLASS_SPECIFIC_PREFIXES):
            skipped.append(k)
        else:
            mismatched.append(f"{k} {tuple(v.shape)} vs model {tuple(dst[k].shape)}")
    ignore = tuple(ignore_prefixes)
    unexpected = [
        k for k in src if k not in dst and not k.endswith("num_batches_tracked") and not k.startswith(ignore)
    ]
    missing = [k for k in dst if k not in src and not k.endswith("num_batches_tracked")]
    missing_allowed = [k for k in missing if k.startswith(ignore)]
    missing_bad = [k for k in missing if k not in missing_allowed]
    problems = []
    if not loaded:
        problems.append(
            f"none of its {len(src)} keys fit the model (is it for another backbone or architecture?)"
        )
    if mismatched:
        problems.append(f"{len(mismatched)} shape mismatch(es): {_short(mismatched)}")
    if missing_bad:
        problems.append(
            f"{len(missing_bad)} model key(s) absent from the file: {_short(missing_bad)} "
            "(list their prefix in init.ignore_prefixes to keep them random)"
        )
    if unexpected:
        problems.append(f"{len(unexpected)} file key(s) the model does not have: {_short(unexpected)}")
    if problems:
        raise InitWeightsError(f"{p}: weights do not fit the configured model: " + "; ".join(problems))
    state = dict(dst)
    state.update({k: src[k].to(dst[k].dtype) for k in loaded})
    model.load_state_dict(state)
    return LoadReport(
        loaded=tuple(loaded), skipped_class_specific=tuple(skipped), missing_allowed=tuple(missing_allowed)
    )
