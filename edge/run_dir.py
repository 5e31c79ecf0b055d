"""The run folder (``--run-dir``): made and checked before the loop starts, its summary written
atomically when it stops."""

from __future__ import annotations

import json
import os
import time
from pathlib import Path
from typing import Any

RUN_FILES = ("targets.jsonl", "summary.json")
"""What marks a folder as holding an earlier run (with any ``*.rrd``)."""


class RunDirError(ValueError):
    """The run folder cannot be used (a file, not writable, or holding an earlier run)."""


def prepare_run_dir(run_dir: Path, *, continue_run: bool) -> None:
    """Create ``run_dir`` and check it is writable; refuse one that holds an earlier run unless
    ``continue_run`` (then the journal is appended to and the recording goes on in new files).
    Raises RunDirError saying what is wrong and what to do."""
    if run_dir.exists() and not run_dir.is_dir():
        raise RunDirError(f"--run-dir {run_dir}: exists and is not a folder; give a folder path")
    try:
        run_dir.mkdir(parents=True, exist_ok=True)
        probe = run_dir / f".nutsedge-write-test-{os.getpid()}"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as exc:
        raise RunDirError(
            f"--run-dir {run_dir}: cannot create or write there ({exc.strerror or exc}); "
            "give a folder this user can write"
        ) from exc
    earlier = [name for name in RUN_FILES if (run_dir / name).exists()] + sorted(
        p.name for p in run_dir.glob("*.rrd")
    )
    if earlier and not continue_run:
        raise RunDirError(
            f"--run-dir {run_dir}: holds an earlier run ({', '.join(earlier[:4])}); give a new "
            "folder, or add --continue to append to that run"
        )


def write_json_atomic(path: Path, obj: Any) -> None:
    """Write JSON to ``path`` through a temporary file and a rename: the file is either the
    old one or the whole new one, never empty or cut (a full disk). Raises OSError."""
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        with open(tmp, "w") as f:
            f.write(json.dumps(obj, indent=1))
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except OSError:
        tmp.unlink(missing_ok=True)
        raise


def new_run_dir(runs_dir: str | Path) -> Path:
    """A new folder name under ``runs_dir``: ``run-YYYYmmdd-HHMMSS`` (``-1``, ``-2``... if taken)."""
    stamp = time.strftime("%Y%m%d-%H%M%S")
    base = Path(runs_dir) / f"run-{stamp}"
    path, k = base, 1
    while path.exists():
        path = base.with_name(f"{base.name}-{k}")
        k += 1
    return path
