"""The storage budget of a file recording: it yields the disk to the target journal (free-space
floor, total-size cap), as pure checks over a folder and a list of files."""

from __future__ import annotations

import contextlib
import shutil
from collections.abc import Sequence
from pathlib import Path

RESUME_MARGIN = 1.25
"""A recording paused for free space resumes when free space is this many times the floor."""


def storage_problem(
    *,
    directory: Path,
    files: Sequence[Path],
    min_free_bytes: int | None,
    max_total_bytes: int | None,
    resuming: bool,
) -> str | None:
    """Why a recording in ``directory`` over ``files`` breaks its storage budget (None: it does not)."""
    if min_free_bytes is not None:
        try:
            free = shutil.disk_usage(directory).free
        except OSError as exc:
            return f"cannot read free space under {directory} ({exc})"
        floor = min_free_bytes * (RESUME_MARGIN if resuming else 1.0)
        if free < floor:
            return (
                f"{free / 1e6:.1f} MB free under {directory}, below the floor of {floor / 1e6:.1f} MB "
                "(rerun.min_free_mb): the recording yields the disk to the target journal"
            )
    if max_total_bytes is not None:
        total = total_bytes(files)
        if total >= max_total_bytes:
            return (
                f"the recording's files hold {total / 1e6:.1f} MB, at its cap of "
                f"{max_total_bytes / 1e6:.1f} MB (rerun.max_total_mb)"
            )
    return None


def total_bytes(files: Sequence[Path]) -> int:
    """Bytes the ``files`` hold together (one that is gone counts 0)."""
    total = 0
    for path in files:
        with contextlib.suppress(OSError):
            total += path.stat().st_size
    return total
