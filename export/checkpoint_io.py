"""Read a trained model for export: a training checkpoint, ``model_final.pt``, a run folder, or
an exported ONNX file with the training config it was trained with (:func:`load_onnx_weights`).

Both files train/training writes hold ``model`` (a state_dict) and ``config``
(:meth:`train.training.config.RunConfig.to_dict`); checkpoints also hold optimiser and RNG state,
which the export ignores.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from train.model.builders import build_model
from train.training.checkpoint import latest_checkpoint, save_checkpoint
from train.training.config import RunConfig, config_from_dict, load_config

FINAL_MODEL = "model_final.pt"


class CheckpointReadError(RuntimeError):
    """The checkpoint cannot be read or does not fit its own configuration."""


@dataclass(frozen=True, kw_only=True)
class LoadedModel:
    model: Any
    """The torchvision detector in eval mode, weights loaded."""
    config: RunConfig
    config_dict: dict[str, Any]
    """The configuration as stored (what the config digest is taken of)."""
    code_version: str
    evaluation: dict[str, Any]
    """``evaluation`` of the file if it has one, else {}."""
    source: Path


def resolve_checkpoint(path: Path) -> Path:
    """A file as given; a run folder gives its ``model_final.pt`` or else its latest checkpoint."""
    if path.is_dir():
        final = path / FINAL_MODEL
        if final.is_file():
            return final
        latest = latest_checkpoint(path)
        if latest is None:
            raise CheckpointReadError(
                f"{path}: a folder with neither {FINAL_MODEL} nor checkpoints/latest.txt"
            )
        return latest
    if not path.is_file():
        raise CheckpointReadError(f"{path}: no such checkpoint; give a .pt file or a training run folder")
    return path


def load_trained(path: Path) -> LoadedModel:
    """Build the model the checkpoint's own config describes and load its weights (strict)."""
    file = resolve_checkpoint(path)
    try:
        payload = torch.load(file, map_location="cpu", weights_only=False)
    except Exception as exc:  # pickle/zip errors have many types; all mean "not a checkpoint"
        raise CheckpointReadError(f"{file}: not a readable torch checkpoint ({exc})") from exc
    if not isinstance(payload, dict) or "model" not in payload or "config" not in payload:
        raise CheckpointReadError(
            f"{file}: not a nutsedge training checkpoint (needs 'model' and 'config'; "
            "use a file from a run folder's checkpoints/ or its model_final.pt)"
        )
    cfg = config_from_dict(payload["config"])
    model = build_model(cfg.model)
    try:
        model.load_state_dict(payload["model"], strict=True)
    except RuntimeError as exc:
        raise CheckpointReadError(
            f"{file}: its weights do not fit the model its config describes: {str(exc).splitlines()[0]}"
        ) from exc
    model.eval()
    evaluation = payload.get("evaluation") or {}
    return LoadedModel(
        model=model,
        config=cfg,
        config_dict=payload["config"],
        code_version=str(payload.get("code_version", "unknown")),
        evaluation=dict(evaluation) if isinstance(evaluation, dict) else {},
        source=file,
    )


def write_random_checkpoint(*, config_path: Path, run_dir: Path, seed: int = 0) -> Path:
    """A checkpoint of the model ``config_path`` describes with random weights, written by
    train/training/checkpoint.py's :func:`save_checkpoint` (for tests and benchmarks while no
    trained checkpoint exists)."""
    from train.training.checkpoint import Position, git_commit

    cfg = load_config(config_path)
    torch.manual_seed(seed)
    model = build_model(cfg.model)
    opt = torch.optim.SGD(model.parameters(), lr=1e-3)
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda _: 1.0)
    return save_checkpoint(
        run_dir,
        model=model,
        optimizer=opt,
        scheduler=sched,
        scaler_state=None,
        position=Position(),
        config=cfg.to_dict(),
        data_digest="random-weights",
        code_version=git_commit(),
    )


def load_onnx_weights(onnx_path: Path, config_path: Path) -> LoadedModel:
    """The weights of an exported ONNX file in the model ``config_path`` describes (its BatchNorm
    folded: ``[model] norm = "frozen"``; train/model/from_onnx.py gives them back exactly), so that
    a shipped file can be exported again with other inference settings without its checkpoint."""
    from train.model.config import ConfigError
    from train.model.weights import InitWeightsError, load_initial_weights

    if not onnx_path.is_file():
        raise CheckpointReadError(f"{onnx_path}: no such ONNX file")
    try:
        cfg = load_config(config_path)
        model = build_model(cfg.model)
        load_initial_weights(model, onnx_path)
    except (ConfigError, InitWeightsError, OSError) as exc:
        raise CheckpointReadError(f"{onnx_path} with --config {config_path}: {exc}") from exc
    model.eval()
    from export.metadata import read_metadata

    meta = read_metadata(onnx_path)
    return LoadedModel(
        model=model,
        config=cfg,
        config_dict=cfg.to_dict(),
        code_version=meta.get("nutsedge.code_version", "unknown"),  # the code that trained the weights
        evaluation={},
        source=onnx_path,
    )
