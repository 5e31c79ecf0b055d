"""The Rerun SDK's private API the recorder uses (edge/rerun_compat.py) is there and works.

This fails loudly on an SDK upgrade that moved it: the recorder would then fall back to the
public ``save`` and leak a blueprint stream (2 threads, ~3 MB) per recording file."""

from __future__ import annotations

import logging
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from edge import rerun_compat
from edge.recording import Recorder


def test_the_sdk_has_the_internals_the_recorder_uses() -> None:
    missing = rerun_compat.missing_internals()
    assert missing == [], (
        "the Rerun SDK changed under edge/rerun_compat.py: " + "; ".join(missing) + ". Re-read the "
        "SDK's rerun.sinks.save and Blueprint, update edge/rerun_compat.py and TESTED_SDK"
    )


def test_rotated_files_take_the_private_path_and_each_opens_with_the_layout(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    caplog.set_level(logging.WARNING, logger="edge.recording")
    rng = np.random.default_rng(0)
    rec = Recorder(
        spec=f"save:{tmp_path / 'r.rrd'}", run_dir=tmp_path, image_scale=1.0, jpeg_quality=95, rotate_mb=0.1
    )
    for k in range(30):
        rec.log_frame(
            frame_index=k, capture_wall_ns=k, image_rgb=rng.integers(0, 255, (160, 240, 3), np.uint8)
        )
        rec.flush(timeout_s=5.0)
    rec.close()
    files = sorted(tmp_path.glob("r-*.rrd"))
    assert len(files) >= 2, files
    assert not [r for r in caplog.records if "blueprint reuse unavailable" in r.getMessage()], "fell back"
    rerun = Path(sys.executable).parent / "rerun"
    for path in files:
        proc = subprocess.run(
            [str(rerun), "rrd", "verify", str(path)], capture_output=True, text=True, timeout=60
        )
        assert proc.returncode == 0, proc.stdout + proc.stderr
        stats = subprocess.run(
            [str(rerun), "rrd", "stats", str(path)], capture_output=True, text=True, timeout=60
        )
        assert "blueprint" in (stats.stdout + stats.stderr).lower() or stats.returncode != 0


def test_the_check_names_each_internal_that_disappears(monkeypatch: pytest.MonkeyPatch) -> None:
    """The check above is only as loud as missing_internals: removing the private names makes it
    say which are gone (as an SDK upgrade that drops them would)."""
    import rerun as rr
    import rerun.blueprint as rrb
    import rerun_bindings

    monkeypatch.delattr(rerun_bindings, "save")
    monkeypatch.delattr(rrb.Blueprint, "_log_to_stream")
    monkeypatch.delattr(rr.RecordingStream, "_from_native")
    monkeypatch.setattr(rr, "__version__", "9.9.9")
    missing = " | ".join(rerun_compat.missing_internals())
    for gone in (
        "rerun_bindings.save is gone",
        "Blueprint._log_to_stream is gone",
        "RecordingStream._from_native is gone",
        "rerun-sdk 9.9.9",
    ):
        assert gone in missing, missing
