"""One stage of the training loop (III-B.3): its datasets, optimiser and schedule (restored on
resume), its epochs of steps with their logs and checkpoints, validation after each epoch, and
the checkpoint at its end. ``run_stage`` moves a ``RunState`` through one stage."""

from __future__ import annotations

import signal
import time
from dataclasses import dataclass, replace

import torch
from torch import nn

from train.training.checkpoint import (
    CheckpointError,
    Position,
    rng_state,
    save_checkpoint,
    set_rng_state,
)
from train.training.config import RunConfig, StageConfig
from train.training.data import DetectionDataset, SampleSpec, collate, epoch_order, load_records
from train.training.distributed import any_rank, barrier, gather_objects, mean_over_ranks, wrap_model
from train.training.progress import append_jsonl, plot_losses, read_jsonl
from train.training.state import RunContext, RunState
from train.training.step import StepParts, TrainingError, make_optimizer, set_trainable, train_step
from train.training.validate import validate


def _ignore_stop_signals(_worker_id: int) -> None:
    """DataLoader workers leave SIGINT/SIGTERM to the main process, which checkpoints and stops;
    systemd (KillMode=control-group) and Ctrl-C send them to the workers too, and a worker that
    dies of them makes the main process raise instead of checkpointing."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)


def stage_datasets(cfg: RunConfig, stage: StageConfig) -> tuple[DetectionDataset, DetectionDataset | None]:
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


@dataclass(frozen=True, kw_only=True)
class StageRun:
    """One stage as it runs: its index, datasets, sizes and the step's parts (optimiser, ...)."""

    index: int
    stage: StageConfig
    train_ds: DetectionDataset
    val_ds: DetectionDataset | None
    global_batch: int
    """Images a step over all processes."""
    steps_per_epoch: int
    total_steps: int
    """Steps of the whole stage (epochs × steps_per_epoch, or fewer: ``max_steps``)."""
    step: StepParts


def open_stage(run: RunContext, state: RunState, index: int) -> StageRun:
    """Datasets, trainable parts, optimiser, schedule and scaler of stage ``index``; on resume,
    their states and the RNG states from ``state.payload`` (then cleared)."""
    cfg, ctx, model = run.cfg, run.ctx, run.model
    stage = cfg.stages[index]
    train_ds, val_ds = stage_datasets(cfg, stage)
    set_trainable(model, stage.train_parts)
    ddp_model: nn.Module = wrap_model(model, ctx)
    global_batch = cfg.train.batch_size * ctx.world_size
    spe = steps_per_epoch(len(train_ds), global_batch, stage)
    total = spe * stage.epochs if not stage.max_steps else min(spe * stage.epochs, stage.max_steps)
    opt, sched = make_optimizer(model, stage, total)
    scaler = torch.amp.GradScaler("cuda") if run.use_scaler else None
    payload = state.payload
    if payload is not None:
        if state.pos.step_in_stage > 0:  # resumed inside this stage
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
    state.payload = None
    return StageRun(
        index=index,
        stage=stage,
        train_ds=train_ds,
        val_ds=val_ds,
        global_batch=global_batch,
        steps_per_epoch=spe,
        total_steps=total,
        step=StepParts(
            model=model,
            ddp_model=ddp_model,
            opt=opt,
            sched=sched,
            scaler=scaler,
            parts=stage.train_parts,
            device=run.device,
            amp_dtype=run.amp_dtype,
            grad_clip_norm=cfg.train.grad_clip_norm,
            run_dir=run.run_dir,
            stage_name=stage.name,
        ),
    )


def save_stage_checkpoint(run: RunContext, s: StageRun, position: Position) -> None:
    """Every rank's RNG state gathered; rank 0 writes the checkpoint; all wait for it."""
    ctx = run.ctx
    states = gather_objects(rng_state(), ctx)
    if ctx.is_main:
        save_checkpoint(
            run.run_dir,
            model=run.model,
            optimizer=s.step.opt,
            scheduler=s.step.sched,
            scaler_state=s.step.scaler.state_dict() if s.step.scaler is not None else None,
            position=position,
            config=run.config_dict,
            data_digest=run.digest,
            code_version=run.code,
            keep=run.cfg.train.keep_checkpoints,
            rng_states=states,
        )
    barrier(ctx)


def _plot(run: RunContext) -> None:
    if run.ctx.is_main:
        plot_losses(read_jsonl(run.losses_path), run.run_dir / "losses.png")


def run_stage(run: RunContext, state: RunState, index: int) -> None:
    """Stage ``index`` from ``state.pos`` to its end, or until a stop (``state.interrupted``)."""
    s = open_stage(run, state, index)
    done_stage = state.pos.step_in_stage >= s.total_steps
    for epoch in range(state.pos.epoch, s.stage.epochs):
        if done_stage:
            break
        done_stage = run_epoch(run, state, s, epoch, done_stage=done_stage)
        if state.interrupted:
            return
        if s.val_ds is not None and run.ctx.is_main:  # after each epoch (or the stage's last step)
            metrics = validate(run.model, s.val_ds, device=run.device)
            append_jsonl(
                run.run_dir / "val.jsonl",
                {"step": state.pos.global_step, "stage": s.stage.name, "epoch": epoch, **metrics},
            )
        barrier(run.ctx)
    state.pos = Position(stage=index + 1, global_step=state.pos.global_step)
    save_stage_checkpoint(run, s, state.pos)
    _plot(run)
    if state.stop and index + 1 < len(run.cfg.stages):  # asked to stop on a stage's last step
        state.interrupted = True


def _epoch_loader(run: RunContext, s: StageRun, epoch: int, first_batch: int) -> torch.utils.data.DataLoader:
    """This rank's batches of ``epoch`` from batch ``first_batch`` on: the epoch's image order is a
    pure function of (seed, stage, epoch); each item is an (epoch, index) pair."""
    cfg, ctx = run.cfg, run.ctx
    order = epoch_order(len(s.train_ds), seed=cfg.seed + 7919 * s.index, epoch=epoch)
    batches = [order[b * s.global_batch : (b + 1) * s.global_batch] for b in range(s.steps_per_epoch)]
    per_rank = cfg.train.batch_size
    this_rank = [
        [(epoch, i) for i in b[ctx.rank * per_rank : (ctx.rank + 1) * per_rank]]
        for b in batches[first_batch:]
    ]
    return torch.utils.data.DataLoader(
        s.train_ds,  # indexed by (epoch, index) pairs
        batch_sampler=this_rank,
        collate_fn=collate,
        num_workers=cfg.train.num_workers,
        generator=torch.Generator().manual_seed(cfg.seed + epoch),
        worker_init_fn=_ignore_stop_signals if cfg.train.num_workers else None,
    )


def run_epoch(run: RunContext, state: RunState, s: StageRun, epoch: int, *, done_stage: bool) -> bool:
    """The steps of ``epoch`` from ``state.pos``: each logged, checkpointed every
    ``checkpoint_every_steps`` or on a stop; returns whether the stage is done."""
    cfg, ctx = run.cfg, run.ctx
    batch_in_epoch = state.pos.batch_in_epoch
    for images, targets in _epoch_loader(run, s, epoch, batch_in_epoch):
        logged = train_step(s.step, images, targets, global_step=state.pos.global_step + 1)
        batch_in_epoch += 1
        state.ran += 1
        pos = state.pos
        state.pos = Position(
            stage=s.index,
            epoch=epoch if batch_in_epoch < s.steps_per_epoch else epoch + 1,
            batch_in_epoch=batch_in_epoch % s.steps_per_epoch,
            step_in_stage=pos.step_in_stage + 1,
            global_step=pos.global_step + 1,
        )
        logged = mean_over_ranks(logged, ctx)
        state.step_losses.append(logged["loss"])
        _log_step(run, state, s, logged)
        done_stage = state.pos.step_in_stage >= s.total_steps
        state.stop = any_rank(
            run.flag.stop or (run.stop_after_steps > 0 and state.ran >= run.stop_after_steps), ctx
        )
        if not done_stage and (state.stop or state.pos.global_step % cfg.train.checkpoint_every_steps == 0):
            save_stage_checkpoint(run, s, state.pos)
            _plot(run)
        if state.stop and not done_stage:
            state.interrupted = True
            break
        if done_stage:
            break
    return done_stage


def _log_step(run: RunContext, state: RunState, s: StageRun, logged: dict[str, float]) -> None:
    """``losses.jsonl`` (rank 0), the progress line and the caller's ``on_step``."""
    if run.ctx.is_main:
        append_jsonl(
            run.losses_path,
            {
                "step": state.pos.global_step,
                "stage": s.stage.name,
                "lr": s.step.sched.get_last_lr()[-1],
                "time": time.time(),
                **logged,
            },
        )
    if run.bar is not None:
        run.bar.update(
            stage=s.stage.name,
            step=state.pos.step_in_stage,
            total=s.total_steps,
            losses=logged,
            images=s.global_batch,
            # --max-steps counts this call's steps (on --resume: from where it resumed)
            steps_left=run.stop_after_steps - state.ran if run.stop_after_steps > 0 else None,
        )
    if run.on_step is not None:
        run.on_step(state.pos.global_step, logged)
