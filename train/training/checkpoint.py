"""Resumable checkpoints: model, optimiser, scheduler, RNG states, position, provenance.

A run folder holds ``checkpoints/step_000123.pt`` files (atomic: written to a temporary name and
renamed) and ``latest.txt`` naming the newest. Each checkpoint also stores the run config, the git
commit of the code (if the source tree is a git checkout) and the digest of the dataset JSONs.
Resuming restores the RNG states (python, numpy, torch) so the run continues the same curve.
"""

from __future__ import annotations

import os
import random
import subprocess
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

CHECKPOINT_DIR = "checkpoints"
LATEST = "latest.txt"
FORMAT_VERSION = 1


class CheckpointError(RuntimeError):
    """A checkpoint is missing, unreadable or from an incompatible run."""


@dataclass(frozen=True, kw_only=True)
class Position:
    """Where training stands: stage index, epoch within it, batches done in that epoch, global step."""

    stage: int = 0
    epoch: int = 0
    batch_in_epoch: int = 0
    step_in_stage: int = 0
    global_step: int = 0


def git_commit(source_dir: Path | None = None) -> str:
    """The code's git commit (``+dirty`` if modified), or "unknown" outside a checkout."""
    where = source_dir or Path(__file__).resolve().parents[2]
    try:
        sha = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=where, capture_output=True, text=True, timeout=5, check=True
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            cwd=where,
            capture_output=True,
            text=True,
            timeout=5,
            check=True,
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return sha + ("+dirty" if dirty else "")


def rng_state() -> dict[str, Any]:
    state: dict[str, Any] = {
        "python": random.getstate(),
        "numpy": np.random.get_state(),
        "torch": torch.get_rng_state(),
    }
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def set_rng_state(state: dict[str, Any]) -> None:
    random.setstate(state["python"])
    np.random.set_state(state["numpy"])
    torch.set_rng_state(state["torch"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def save_checkpoint(
    run_dir: Path,
    *,
    model: torch.nn.Module,
    optimizer: torch.optim.Optimizer,
    scheduler: torch.optim.lr_scheduler.LRScheduler,
    scaler_state: dict[str, Any] | None,
    position: Position,
    config: dict[str, Any],
    data_digest: str,
    code_version: str,
    keep: int = 2,
    rng_states: list[Any] | None = None,
) -> Path:
    """Write a checkpoint atomically and point ``latest.txt`` at it; prune to ``keep`` files.

    rng_states: one :func:`rng_state` per process in rank order (default: this process's).
    """
    folder = run_dir / CHECKPOINT_DIR
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"step_{position.global_step:08d}.pt"
    payload = {
        "format_version": FORMAT_VERSION,
        "model": model.state_dict(),
        "optimizer": optimizer.state_dict(),
        "scheduler": scheduler.state_dict(),
        "scaler": scaler_state,
        "rng": rng_states if rng_states is not None else [rng_state()],
        "position": position.__dict__.copy(),
        "config": config,
        "data_digest": data_digest,
        "code_version": code_version,
        "torch_version": torch.__version__,
    }
    tmp = path.with_suffix(".pt.tmp")
    torch.save(payload, tmp)
    os.replace(tmp, path)
    latest_tmp = run_dir / (LATEST + ".tmp")
    latest_tmp.write_text(path.name + "\n")
    os.replace(latest_tmp, run_dir / LATEST)
    old = sorted(folder.glob("step_*.pt"))
    for stale in old[: max(len(old) - keep, 0)]:
        stale.unlink()
    return path


def latest_checkpoint(run_dir: Path) -> Path | None:
    """The newest checkpoint of a run folder, or None if it has none."""
    marker = run_dir / LATEST
    if not marker.is_file():
        return None
    path = run_dir / CHECKPOINT_DIR / marker.read_text().strip()
    if not path.is_file():
        raise CheckpointError(
            f"{marker} names {path.name}, which does not exist; delete {marker} to start over"
        )
    return path


def load_checkpoint(path: Path) -> dict[str, Any]:
    """Read a checkpoint written by :func:`save_checkpoint` (RNG states need full unpickling)."""
    try:
        payload: dict[str, Any] = torch.load(path, map_location="cpu", weights_only=False)
    except (OSError, RuntimeError, EOFError) as exc:
        raise CheckpointError(f"{path}: unreadable checkpoint ({exc})") from exc
    if payload.get("format_version") != FORMAT_VERSION:
        raise CheckpointError(f"{path}: format_version {payload.get('format_version')} != {FORMAT_VERSION}")
    return payload
