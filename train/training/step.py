"""One optimiser step of the training loop and what it is built from: the losses each stage
trains (``LOSS_PART``), precision and autocast, the optimiser with its warm-up and cosine schedule,
the forward pass, and the stop on a non-finite loss or gradient (before any weight changes)."""

from __future__ import annotations

import math
from contextlib import AbstractContextManager, nullcontext
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from torch import nn

from train.model.builders import parameter_groups
from train.training.checkpoint import latest_checkpoint
from train.training.config import StageConfig
from train.training.data import Target

LOSS_PART = {
    "loss_objectness": "rpn",
    "loss_rpn_box_reg": "rpn",
    "loss_classifier": "box_head",
    "loss_box_reg": "box_head",
    "loss_mask": "mask_head",
    "loss_centre": "mask_head",
    "loss_centre_map": "centre_map",
}


class TrainingError(RuntimeError):
    """Training cannot start or go on (bad data for the configured loss, a non-finite loss, ...)."""


def non_finite_message(run_dir: Path, stage: str, step: int, logged: dict[str, float]) -> str:
    """What a non-finite loss or gradient means, where the last good weights are, what to change."""
    last = latest_checkpoint(run_dir)
    where = (
        f"the last good checkpoint is {last} (resume with --resume {run_dir})"
        if last
        else "no checkpoint yet"
    )
    parts = ", ".join(f"{k} {v:.4g}" for k, v in logged.items())
    return (
        f"stage {stage!r} step {step}: non-finite training values ({parts}); stopped before the optimiser "
        f"step, so no weight was changed; {where}. Try a lower stages.lr or a longer warmup_steps, a "
        'smaller train.grad_clip_norm, precision = "fp32", or check the data for huge or degenerate '
        "boxes (`nutsedge data check`)"
    )


def resolve_precision(precision: str, device: str) -> tuple[torch.dtype | None, bool]:
    """(autocast dtype or None for fp32, whether a GradScaler is needed)."""
    cuda = device.startswith("cuda")
    if precision == "auto":
        if cuda:
            return (torch.bfloat16, False) if torch.cuda.is_bf16_supported() else (torch.float16, True)
        # Measured on the 2-core dev machine (AVX512 + AMX, benchmarks/bench_train.py):
        # MobileNetV3-FPN at 640x427 trains 2.6x faster under bf16 autocast than in fp32.
        return (torch.bfloat16, False) if torch.ops.mkldnn._is_mkldnn_bf16_supported() else (None, False)
    if precision == "fp32":
        return None, False
    if precision == "bf16":
        return torch.bfloat16, False
    if not cuda:
        raise TrainingError("train.precision: 'fp16' needs a CUDA device; use 'bf16' or 'fp32' on CPU")
    return torch.float16, True


def autocast_context(device: str, dtype: torch.dtype | None) -> AbstractContextManager[Any]:
    if dtype is None:
        return nullcontext()
    return torch.autocast(device_type="cuda" if device.startswith("cuda") else "cpu", dtype=dtype)


def set_trainable(model: nn.Module, parts: tuple[str, ...]) -> None:
    for part, params in parameter_groups(model).items():
        for p in params:
            p.requires_grad_(part in parts)


def make_optimizer(
    model: nn.Module, stage: StageConfig, total_steps: int
) -> tuple[torch.optim.Optimizer, torch.optim.lr_scheduler.LambdaLR]:
    """AdamW or SGD with the backbone at ``lr × backbone_lr_mult`` and the parameters under each
    of ``lr_mult_by_prefix`` at ``lr × `` its multiplier; linear warm-up then cosine."""
    name_of = {id(p): n for n, p in model.named_parameters()}
    # Groups in a fixed order (backbone, rest, then each prefix), each in parameter_groups'
    # order, so that a resumed optimizer's state lines up with the run that saved it.
    keyed: dict[str, list[nn.Parameter]] = {
        "backbone": [],
        "rest": [],
        **{k: [] for k in stage.lr_mult_by_prefix},
    }
    for part, params in parameter_groups(model).items():
        for p in params:
            if not p.requires_grad:
                continue
            prefix = next((k for k in stage.lr_mult_by_prefix if name_of[id(p)].startswith(k)), None)
            keyed[prefix if prefix is not None else "backbone" if part == "backbone" else "rest"].append(p)
    unmatched = [k for k in stage.lr_mult_by_prefix if not keyed[k]]
    if unmatched:
        raise TrainingError(
            f"stage {stage.name!r}: lr_mult_by_prefix {unmatched} match(es) no trainable parameter "
            "(parameter names start with backbone., rpn. or roi_heads.; check the spelling and train_parts)"
        )
    mults = {"backbone": stage.backbone_lr_mult, "rest": 1.0, **stage.lr_mult_by_prefix}
    param_groups: list[dict[str, Any]] = [
        {"params": ps, "lr": stage.lr * mults[k]} for k, ps in keyed.items() if ps
    ]
    if not param_groups:
        raise TrainingError(
            f"stage {stage.name!r}: no trainable parameters (train_parts = {stage.train_parts})"
        )
    opt: torch.optim.Optimizer
    if stage.optimizer == "adamw":
        opt = torch.optim.AdamW(param_groups, lr=stage.lr, weight_decay=stage.weight_decay)
    else:
        opt = torch.optim.SGD(
            param_groups, lr=stage.lr, momentum=stage.momentum, weight_decay=stage.weight_decay
        )
    warm = stage.warmup_steps

    def factor(step: int) -> float:
        if warm and step < warm:
            return (step + 1) / warm
        t = (step - warm) / max(total_steps - warm, 1)
        return 0.5 * (1.0 + math.cos(math.pi * min(t, 1.0)))

    return opt, torch.optim.lr_scheduler.LambdaLR(opt, factor)


def forward_losses(
    model: nn.Module,
    images: list[torch.Tensor],
    targets: list[Target],
    *,
    parts: tuple[str, ...],
    device: str,
    amp_dtype: torch.dtype | None,
) -> tuple[torch.Tensor, dict[str, float]]:
    """Move a batch to ``device``, run the model, return (total of the trainable parts' losses, all)."""
    images = [im.to(device, non_blocking=True) for im in images]
    targets = [{k: v.to(device, non_blocking=True) for k, v in t.items()} for t in targets]
    with autocast_context(device, amp_dtype):
        loss_dict: dict[str, torch.Tensor] = model(images, targets)
    used = [v.float() for k, v in loss_dict.items() if LOSS_PART.get(k, "box_head") in parts]
    total = torch.stack(used).sum()
    logged = {k: float(v.detach()) for k, v in loss_dict.items()}
    logged["loss"] = float(total.detach())
    return total, logged


@dataclass(frozen=True, kw_only=True)
class StepParts:
    """What one step needs besides the batch: the (possibly DDP-wrapped) model, the stage's
    optimiser, schedule and scaler, and where to point a non-finite failure."""

    model: nn.Module
    """The model itself: its trainable parameters are the ones clipped."""
    ddp_model: nn.Module
    """What the forward pass runs (``model`` itself on one process)."""
    opt: torch.optim.Optimizer
    sched: torch.optim.lr_scheduler.LRScheduler
    scaler: torch.amp.GradScaler | None
    parts: tuple[str, ...]
    device: str
    amp_dtype: torch.dtype | None
    grad_clip_norm: float
    run_dir: Path
    stage_name: str


def train_step(
    step: StepParts, images: list[torch.Tensor], targets: list[Target], *, global_step: int
) -> dict[str, float]:
    """Forward, backward, clip, optimiser and schedule step on one batch; the losses it logged.

    Raises ``TrainingError`` (``non_finite_message``) before the optimiser step when the loss or
    the clipped gradient norm is not finite, so the weights stay the last good ones.
    ``global_step``: the number this step will have (1-based), for the message."""
    total_loss, logged = forward_losses(
        step.ddp_model,
        images,
        targets,
        parts=step.parts,
        device=step.device,
        amp_dtype=step.amp_dtype,
    )
    if not math.isfinite(logged["loss"]):
        raise TrainingError(non_finite_message(step.run_dir, step.stage_name, global_step, logged))
    opt, scaler = step.opt, step.scaler
    opt.zero_grad(set_to_none=True)
    if scaler is not None:
        scaler.scale(total_loss).backward()
        scaler.unscale_(opt)
    else:
        total_loss.backward()
    if step.grad_clip_norm > 0:
        grad_norm = torch.nn.utils.clip_grad_norm_(
            [p for p in step.model.parameters() if p.requires_grad], step.grad_clip_norm
        )
        if not math.isfinite(float(grad_norm)):
            # The weights are still the last good ones: nothing is stepped.
            raise TrainingError(
                non_finite_message(
                    step.run_dir, step.stage_name, global_step, {**logged, "grad_norm": float(grad_norm)}
                )
            )
    if scaler is not None:
        scaler.step(opt)
        scaler.update()
    else:
        opt.step()
    step.sched.step()
    return logged
