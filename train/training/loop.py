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
"""

from __future__ import annotations

import json
import math
import random
import signal
import time
from collections.abc import Callable, Iterator
from contextlib import AbstractContextManager, contextmanager, nullcontext
from dataclasses import dataclass, replace
from pathlib import Path
from types import FrameType
from typing import Any

import numpy as np
import torch
from torch import nn

from train.model.builders import build_model, parameter_groups
from train.model.efficientnet_lite import Lite0LoadReport, load_lite0_imagenet, resolve_weights_path
from train.model.weights import load_initial_weights
from train.progress import ProgressLine
from train.training.checkpoint import (
    CheckpointError,
    Position,
    git_commit,
    latest_checkpoint,
    load_checkpoint,
    rng_state,
    save_checkpoint,
    set_rng_state,
)
from train.training.config import RunConfig, StageConfig
from train.training.data import (
    DetectionDataset,
    SampleSpec,
    Target,
    collate,
    data_digest,
    epoch_order,
    load_records,
)
from train.training.distributed import (
    DistContext,
    any_rank,
    barrier,
    gather_objects,
    mean_over_ranks,
    wrap_model,
)
from train.training.progress import (
    append_jsonl,
    plot_losses,
    read_jsonl,
    truncate_jsonl_after_step,
)
from train.training.validate import validate

LOSS_PART = {
    "loss_objectness": "rpn",
    "loss_rpn_box_reg": "rpn",
    "loss_classifier": "box_head",
    "loss_box_reg": "box_head",
    "loss_mask": "mask_head",
}


class TrainingError(RuntimeError):
    """Training cannot start or go on (bad data for the configured loss, a non-finite loss, ...)."""


@dataclass(frozen=True, kw_only=True)
class RunResult:
    position: Position
    interrupted: bool
    losses: list[float]
    """The total loss of every step this call ran (rank 0's view, averaged over ranks)."""


def _ignore_stop_signals(_worker_id: int) -> None:
    """DataLoader workers leave SIGINT/SIGTERM to the main process, which checkpoints and stops;
    systemd (KillMode=control-group) and Ctrl-C send them to the workers too, and a worker that
    dies of them makes the main process raise instead of checkpointing."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)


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
    """AdamW or SGD with the backbone at ``lr × backbone_lr_mult``; linear warm-up then cosine."""
    groups = parameter_groups(model)
    backbone = [p for p in groups["backbone"] if p.requires_grad]
    rest = [p for k, ps in groups.items() if k != "backbone" for p in ps if p.requires_grad]
    param_groups: list[dict[str, Any]] = []
    if backbone:
        param_groups.append({"params": backbone, "lr": stage.lr * stage.backbone_lr_mult})
    if rest:
        param_groups.append({"params": rest, "lr": stage.lr})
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


class StopFlag:
    """Set by SIGINT / SIGTERM; the loop checkpoints at the next step boundary and returns."""

    def __init__(self) -> None:
        self.stop = False

    def __call__(self, signum: int, frame: FrameType | None) -> None:
        self.stop = True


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


def _stage_datasets(cfg: RunConfig, stage: StageConfig) -> tuple[DetectionDataset, DetectionDataset | None]:
    spec = SampleSpec(
        width_px=cfg.model.input_width_px,
        height_px=cfg.model.input_height_px,
        sigma_px=cfg.train.sigma_px,
        flip=cfg.train.flip,
        seed=cfg.seed,
    )
    train_ds = DetectionDataset(records=load_records(stage.train_json), spec=spec)
    val_ds = None
    if stage.val_json:
        val_ds = DetectionDataset(records=load_records(stage.val_json), spec=replace(spec, flip=False))
    if cfg.model.has_mask and cfg.model.mask_loss == "ce" and "skeleton" in train_ds.levels:
        raise TrainingError(
            f"stage {stage.name!r}: model.mask_loss 'ce' (eq. (5)) needs binary masks but {stage.train_json} has "
            "skeleton-level images; use mask_loss 'kl' (eq. (6)) or a mask-level dataset"
        )
    return train_ds, val_ds


def steps_per_epoch(n_images: int, global_batch: int, stage: StageConfig) -> int:
    n = n_images // global_batch
    if n == 0:
        raise TrainingError(
            f"stage {stage.name!r}: {n_images} images is fewer than one global batch ({global_batch}); "
            "lower train.batch_size or use more processes' worth of data"
        )
    return n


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
    device = ctx.device
    if cfg.train.num_threads:
        torch.set_num_threads(cfg.train.num_threads)
    run_dir.mkdir(parents=True, exist_ok=True)
    seed_everything(cfg.seed + ctx.rank)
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
    model.to(device)
    all_json = [p for s in cfg.stages for p in (*s.train_json, *s.val_json)]
    digest = data_digest(all_json)
    code = git_commit()
    config_dict = cfg.to_dict()

    pos = Position()
    payload: dict[str, Any] | None = None
    ckpt = latest_checkpoint(run_dir) if resume else None
    if resume and ckpt is None and ctx.is_main:
        print(f"nutsedge train: {run_dir} has no checkpoint; starting from step 0", flush=True)
    if ckpt is not None:
        payload = load_checkpoint(ckpt)
        if payload["config"] != config_dict:
            raise CheckpointError(
                f"{ckpt}: saved with a different config; resume with the same config or start a new run folder"
            )
        model.load_state_dict(payload["model"])
        pos = Position(**payload["position"])
    losses_path = run_dir / "losses.jsonl"
    if ctx.is_main:
        (run_dir / "config.json").write_text(
            json.dumps({"config": config_dict, "code_version": code, "data_digest": digest}, indent=2)
        )
        truncate_jsonl_after_step(losses_path, pos.global_step)

    amp_dtype, use_scaler = resolve_precision(cfg.train.precision, device)
    flag = StopFlag()
    bar = ProgressLine() if (progress and ctx.is_main) else None
    step_losses: list[float] = []
    ran = 0
    interrupted = False
    stop = False
    with signals_caught(flag):
        for si in range(pos.stage, len(cfg.stages)):
            stage = cfg.stages[si]
            train_ds, val_ds = _stage_datasets(cfg, stage)
            set_trainable(model, stage.train_parts)
            ddp_model = wrap_model(model, ctx)
            global_batch = cfg.train.batch_size * ctx.world_size
            spe = steps_per_epoch(len(train_ds), global_batch, stage)
            total = spe * stage.epochs if not stage.max_steps else min(spe * stage.epochs, stage.max_steps)
            opt, sched = make_optimizer(model, stage, total)
            scaler = torch.amp.GradScaler("cuda") if use_scaler else None
            if payload is not None:
                if pos.step_in_stage > 0:  # resumed inside this stage
                    opt.load_state_dict(payload["optimizer"])
                    sched.load_state_dict(payload["scheduler"])
                    if scaler is not None and payload["scaler"] is not None:
                        scaler.load_state_dict(payload["scaler"])
                states = payload["rng"]
                if len(states) != ctx.world_size:
                    raise CheckpointError(
                        f"the checkpoint was written by {len(states)} process(es), this run has {ctx.world_size}; "
                        "resume with the same number of processes"
                    )
                set_rng_state(states[ctx.rank])
            payload = None

            def checkpoint(
                position: Position,
                opt: torch.optim.Optimizer = opt,
                sched: torch.optim.lr_scheduler.LRScheduler = sched,
                scaler: torch.amp.GradScaler | None = scaler,
            ) -> None:
                states = gather_objects(rng_state(), ctx)
                if ctx.is_main:
                    save_checkpoint(
                        run_dir,
                        model=model,
                        optimizer=opt,
                        scheduler=sched,
                        scaler_state=scaler.state_dict() if scaler is not None else None,
                        position=position,
                        config=config_dict,
                        data_digest=digest,
                        code_version=code,
                        keep=cfg.train.keep_checkpoints,
                        rng_states=states,
                    )
                barrier(ctx)

            done_stage = pos.step_in_stage >= total
            for epoch in range(pos.epoch, stage.epochs):
                if done_stage:
                    break
                order = epoch_order(len(train_ds), seed=cfg.seed + 7919 * si, epoch=epoch)
                batches = [order[b * global_batch : (b + 1) * global_batch] for b in range(spe)]
                mine = [
                    [
                        (epoch, i)
                        for i in b[ctx.rank * cfg.train.batch_size : (ctx.rank + 1) * cfg.train.batch_size]
                    ]
                    for b in batches[pos.batch_in_epoch :]
                ]
                loader = torch.utils.data.DataLoader(
                    train_ds,  # indexed by (epoch, index) pairs
                    batch_sampler=mine,
                    collate_fn=collate,
                    num_workers=cfg.train.num_workers,
                    generator=torch.Generator().manual_seed(cfg.seed + epoch),
                    worker_init_fn=_ignore_stop_signals if cfg.train.num_workers else None,
                )
                b_in_epoch = pos.batch_in_epoch
                for images, targets in loader:
                    total_loss, logged = forward_losses(
                        ddp_model,
                        images,
                        targets,
                        parts=stage.train_parts,
                        device=device,
                        amp_dtype=amp_dtype,
                    )
                    if not math.isfinite(logged["loss"]):
                        raise TrainingError(
                            non_finite_message(run_dir, stage.name, pos.global_step + 1, logged)
                        )
                    opt.zero_grad(set_to_none=True)
                    if scaler is not None:
                        scaler.scale(total_loss).backward()
                        scaler.unscale_(opt)
                    else:
                        total_loss.backward()
                    if cfg.train.grad_clip_norm > 0:
                        grad_norm = torch.nn.utils.clip_grad_norm_(
                            [p for p in model.parameters() if p.requires_grad], cfg.train.grad_clip_norm
                        )
                        if not math.isfinite(float(grad_norm)):
                            # The weights are still the last good ones: nothing is stepped.
                            raise TrainingError(
                                non_finite_message(
                                    run_dir,
                                    stage.name,
                                    pos.global_step + 1,
                                    {**logged, "grad_norm": float(grad_norm)},
                                )
                            )
                    if scaler is not None:
                        scaler.step(opt)
                        scaler.update()
                    else:
                        opt.step()
                    sched.step()
                    b_in_epoch += 1
                    ran += 1
                    pos = Position(
                        stage=si,
                        epoch=epoch if b_in_epoch < spe else epoch + 1,
                        batch_in_epoch=b_in_epoch % spe,
                        step_in_stage=pos.step_in_stage + 1,
                        global_step=pos.global_step + 1,
                    )
                    logged = mean_over_ranks(logged, ctx)
                    step_losses.append(logged["loss"])
                    if ctx.is_main:
                        append_jsonl(
                            losses_path,
                            {
                                "step": pos.global_step,
                                "stage": stage.name,
                                "lr": sched.get_last_lr()[-1],
                                "time": time.time(),
                                **logged,
                            },
                        )
                    if bar is not None:
                        bar.update(
                            stage=stage.name,
                            step=pos.step_in_stage,
                            total=total,
                            losses=logged,
                            images=global_batch,
                            # --max-steps counts this call's steps (on --resume: from where it resumed)
                            steps_left=stop_after_steps - ran if stop_after_steps > 0 else None,
                        )
                    if on_step is not None:
                        on_step(pos.global_step, logged)
                    done_stage = pos.step_in_stage >= total
                    stop = any_rank(flag.stop or (stop_after_steps > 0 and ran >= stop_after_steps), ctx)
                    if not done_stage and (stop or pos.global_step % cfg.train.checkpoint_every_steps == 0):
                        checkpoint(pos)
                        if ctx.is_main:
                            plot_losses(read_jsonl(losses_path), run_dir / "losses.png")
                    if stop and not done_stage:
                        interrupted = True
                        break
                    if done_stage:
                        break
                if interrupted:
                    break
                if val_ds is not None and ctx.is_main:  # after each epoch (or the stage's last step)
                    metrics = validate(model, val_ds, device=device)
                    append_jsonl(
                        run_dir / "val.jsonl",
                        {"step": pos.global_step, "stage": stage.name, "epoch": epoch, **metrics},
                    )
                barrier(ctx)
            if interrupted:
                break
            pos = Position(stage=si + 1, global_step=pos.global_step)
            checkpoint(pos)
            if ctx.is_main:
                plot_losses(read_jsonl(losses_path), run_dir / "losses.png")
            if stop and si + 1 < len(cfg.stages):  # asked to stop on a stage's last step
                interrupted = True
                break
    if bar is not None:
        bar.close()
    if not interrupted and ctx.is_main:
        torch.save(
            {"model": model.state_dict(), "config": config_dict, "code_version": code, "data_digest": digest},
            run_dir / "model_final.pt",
        )
    return RunResult(position=pos, interrupted=interrupted, losses=step_losses)
