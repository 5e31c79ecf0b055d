"""What a training run carries: ``RunContext``, fixed for the run (config, model, where it writes,
precision, the stop flag), and ``RunState``, what moves from step to step and stage to stage
(the position, the checkpoint still to restore, the losses, whether to stop)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType
from typing import Any

import torch
from torch import nn

from train.progress import ProgressLine
from train.training.checkpoint import Position
from train.training.config import RunConfig
from train.training.distributed import DistContext


class StopFlag:
    """Set by SIGINT / SIGTERM; the loop checkpoints at the next step boundary and returns."""

    def __init__(self) -> None:
        self.stop = False

    def __call__(self, signum: int, frame: FrameType | None) -> None:
        self.stop = True


@dataclass(frozen=True, kw_only=True)
class RunContext:
    cfg: RunConfig
    run_dir: Path
    ctx: DistContext
    model: nn.Module
    config_dict: dict[str, Any]
    digest: str
    """Of the run's data files (``data_digest``), stored in every checkpoint."""
    code: str
    """The code's version (``git_commit``), stored in every checkpoint."""
    amp_dtype: torch.dtype | None
    use_scaler: bool
    flag: StopFlag
    bar: ProgressLine | None
    stop_after_steps: int
    """> 0: stop (with a checkpoint) after this many steps of this call."""
    on_step: Callable[[int, dict[str, float]], None] | None

    @property
    def device(self) -> str:
        return self.ctx.device

    @property
    def losses_path(self) -> Path:
        return self.run_dir / "losses.jsonl"


@dataclass(kw_only=True)
class RunState:
    pos: Position
    payload: dict[str, Any] | None
    """The checkpoint resumed from, until the stage it stopped in has restored its states."""
    step_losses: list[float] = field(default_factory=list)
    """The total loss of every step this call ran (averaged over ranks)."""
    ran: int = 0
    """Steps this call ran."""
    interrupted: bool = False
    stop: bool = False
    """A stop was asked for (signal or ``stop_after_steps``) at the last step, on some rank."""
