"""The training loop: stages in order (III-B.3), checkpoints, resume, signals, logs, DDP, AMP.

Stage 1 of the paper trains backbone, RPN and box head on raw images with boxes (D_r); stage 2
trains the mask branch and fine-tunes the rest on synthetic images with masks or P_S. Each stage
names its datasets, length, optimiser and ``train_parts``; one stage with all parts is a single-
stage run. Parts left out are frozen and their losses left out of the total.

Reproducibility: every process seeds python/numpy/torch with ``seed + rank``; the image order of
an epoch and each image's flips are pure functions of (seed, epoch, index); a checkpoint stores
the RNG states, so a resumed run draws the same RPN / RoI samples and repeats the uninterrupted
loss sequence. Run output (``run_dir``): ``checkpoints/``, ``latest.txt``, ``losses.jsonl``,
``losses.png``, ``val.jsonl``, ``config.json``, ``model_final.pt``.

Layout, as torchvision's reference scripts: ``train_run`` (here) sets the run up and walks the
stages; ``train.training.stage`` runs one stage (its epochs, logs, checkpoints, validation);
``train.training.step`` is one optimiser step; ``train.training.state`` holds what the run
carries (``RunContext``, ``RunState``).
"""

from __future__ import annotations

import json
import random
import signal
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from train.model.builders import build_model
from train.model.efficientnet_lite import Lite0LoadReport, load_lite0_imagenet, resolve_weights_path
from train.model.weights import load_initial_weights
from train.progress import ProgressLine
from train.training.checkpoint import (
    CheckpointError,
    Position,
    git_commit,
    latest_checkpoint,
    load_checkpoint,
)
from train.training.config import ConfigError, RunConfig, config_from_dict
from train.training.data import data_digest
from train.training.distributed import DistContext
from train.training.progress import truncate_jsonl_after_step
from train.training.stage import run_stage, stage_datasets, steps_per_epoch
from train.training.state import RunContext, RunState, StopFlag
from train.training.step import (
    LOSS_PART,
    TrainingError,
    autocast_context,
    forward_losses,
    make_optimizer,
    non_finite_message,
    resolve_precision,
    set_trainable,
    train_step,
)

__all__ = [
    "LOSS_PART",
    "RunResult",
    "StopFlag",
    "TrainingError",
    "autocast_context",
    "forward_losses",
    "load_backbone_weights",
    "make_optimizer",
    "non_finite_message",
    "resolve_precision",
    "seed_everything",
    "set_trainable",
    "signals_caught",
    "stage_datasets",
    "steps_per_epoch",
    "train_run",
    "train_step",
]


@dataclass(frozen=True, kw_only=True)
class RunResult:
    position: Position
    interrupted: bool
    losses: list[float]
    """The total loss of every step this call ran (rank 0's view, averaged over ranks)."""


def load_backbone_weights(model: nn.Module, spec: str) -> Lite0LoadReport:
    """ImageNet weights into the EfficientNet-Lite0 body of ``model`` (``[init] backbone_weights_path``)."""
    body = getattr(getattr(model, "backbone", None), "body", None)
    net = getattr(body, "net", None)
    if net is None:
        raise TrainingError("init.backbone_weights_path: the model has no EfficientNet-Lite0 body")
    return load_lite0_imagenet(net, resolve_weights_path(spec))


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)


@contextmanager
def signals_caught(flag: StopFlag) -> Iterator[None]:
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = {s: signal.signal(s, flag) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)


def _build_model(cfg: RunConfig, ctx: DistContext) -> nn.Module:
    """The configured model with its initial weights (backbone, then ``init.weights_path``), on the device."""
    model = build_model(cfg.model)
    if cfg.init.backbone_weights_path:
        report = load_backbone_weights(model, cfg.init.backbone_weights_path)
        if ctx.is_main:
            print(
                f"nutsedge train: backbone from {cfg.init.backbone_weights_path}: {len(report.loaded)} tensors "
                f"loaded; unused (classifier head): {', '.join(report.unused) or 'none'}",
                flush=True,
            )
    if cfg.init.weights_path:
        load_initial_weights(model, cfg.init.weights_path, ignore_prefixes=cfg.init.ignore_prefixes)
    model.to(ctx.device)
    return model


def _resumed(
    model: nn.Module, run_dir: Path, config_dict: dict[str, Any], *, resume: bool, ctx: DistContext
) -> RunState:
    """Where this call starts: step 0, or the latest checkpoint's position (its weights loaded
    into ``model``; the optimiser and RNG states are restored by the stage it stopped in)."""
    ckpt = latest_checkpoint(run_dir) if resume else None
    if resume and ckpt is None and ctx.is_main:
        print(f"nutsedge train: {run_dir} has no checkpoint; starting from step 0", flush=True)
    if ckpt is None:
        return RunState(pos=Position(), payload=None)
    payload = load_checkpoint(ckpt)
    if _with_defaults(payload["config"]) != config_dict:
        raise CheckpointError(
            f"{ckpt}: saved with a different config; resume with the same config or start a new run folder"
        )
    model.load_state_dict(payload["model"])
    return RunState(pos=Position(**payload["position"]), payload=payload)


def _with_defaults(saved: dict[str, Any]) -> dict[str, Any] | None:
    """A checkpoint's config as this code writes it: keys added since (with their defaults)
    filled in, so that a run saved before a new setting existed still resumes; None when it no
    longer parses."""
    try:
        return config_from_dict(saved).to_dict()
    except (ConfigError, TypeError, ValueError):
        return None


def train_run(
    cfg: RunConfig,
    run_dir: Path,
    *,
    ctx: DistContext | None = None,
    resume: bool = False,
    stop_after_steps: int = 0,
    progress: bool = True,
    on_step: Callable[[int, dict[str, float]], None] | None = None,
) -> RunResult:
    """Train ``cfg`` into ``run_dir``; ``resume`` continues from its latest checkpoint.

    ``stop_after_steps`` > 0 stops (with a checkpoint) after that many steps of this call, as a
    SIGTERM would: tests use it to interrupt a run deterministically.
    """
    ctx = ctx or DistContext()
    if cfg.train.num_threads:
        torch.set_num_threads(cfg.train.num_threads)
    run_dir.mkdir(parents=True, exist_ok=True)
    seed_everything(cfg.seed + ctx.rank)
    model = _build_model(cfg, ctx)
    all_json = [p for s in cfg.stages for p in (*s.train_json, *s.val_json)]
    digest = data_digest(all_json)
    code = git_commit()
    config_dict = cfg.to_dict()
    state = _resumed(model, run_dir, config_dict, resume=resume, ctx=ctx)
    if ctx.is_main:
        (run_dir / "config.json").write_text(
            json.dumps({"config": config_dict, "code_version": code, "data_digest": digest}, indent=2)
        )
        truncate_jsonl_after_step(run_dir / "losses.jsonl", state.pos.global_step)
    amp_dtype, use_scaler = resolve_precision(cfg.train.precision, ctx.device)
    run = RunContext(
        cfg=cfg,
        run_dir=run_dir,
        ctx=ctx,
        model=model,
        config_dict=config_dict,
        digest=digest,
        code=code,
        amp_dtype=amp_dtype,
        use_scaler=use_scaler,
        flag=StopFlag(),
        bar=ProgressLine() if (progress and ctx.is_main) else None,
        stop_after_steps=stop_after_steps,
        on_step=on_step,
    )
    with signals_caught(run.flag):
        for index in range(state.pos.stage, len(cfg.stages)):
            run_stage(run, state, index)
            if state.interrupted:
                break
    if run.bar is not None:
        run.bar.close()
    if not state.interrupted and ctx.is_main:
        torch.save(
            {"model": model.state_dict(), "config": config_dict, "code_version": code, "data_digest": digest},
            run_dir / "model_final.pt",
        )
    return RunResult(position=state.pos, interrupted=state.interrupted, losses=state.step_losses)
