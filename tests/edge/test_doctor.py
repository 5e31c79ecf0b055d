"""``nutsedge doctor`` on the built-in defaults: an uncalibrated camera is a WARN, not a FAIL."""

from __future__ import annotations

from pathlib import Path

import pytest

from edge.cli import main as nutsedge


def test_an_uncalibrated_camera_is_a_warning_and_doctor_exits_0(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    rc = nutsedge(["doctor", "--set", f'run.runs_dir="{tmp_path}"'])
    out = capsys.readouterr().out
    lines = {line.split(":")[0] for line in out.splitlines()}
    assert "WARN calibration" in lines, out
    assert not any(line.startswith("FAIL") for line in out.splitlines()), out
    assert {"ok   config", "ok   model", "ok   camera", "ok   link"} <= lines, out
    # It says where the spray point comes from: with the default centre_source ("peak", weight
    # 0.75, blended with the head), three quarters of the way from the shipped model's centre head
    # to the peak of its centre map each detection holds.
    from edge.config import Config
    from edge.inference import InferenceEngine
    from edge.parts import model_path

    eng = InferenceEngine(model_path=model_path(Config()), threads=1)
    assert "centres" in eng.output_names and eng.centre_map is not None
    expected = "0.75 of the way from the centre head to the centre map's peak each detection holds"
    assert f"centres from {expected}" in out, out
    assert rc == 0


def test_doctor_names_the_configured_centre_source(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    rc = nutsedge(["doctor", "--set", f'run.runs_dir="{tmp_path}"', "--set", 'model.centre_source="decoder"'])
    out = capsys.readouterr().out
    assert "centres from the skeleton decoder" in out, out
    assert rc == 0


def test_a_broken_part_is_a_fail_and_doctor_exits_1(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    rc = nutsedge(
        ["doctor", "--set", f'run.runs_dir="{tmp_path}"', "--set", 'link.url="/dev/nutsedge-no-such-tty"']
    )
    out = capsys.readouterr().out
    assert "FAIL link: /dev/nutsedge-no-such-tty at 57600 baud: cannot open" in out, out
    assert rc == 1


def test_a_reach_wider_than_the_view_is_a_warning(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    rc = nutsedge(
        ["doctor", "--set", f'run.runs_dir="{tmp_path}"', "--set", "targets.reach_y_m=[-0.45, 0.45]"]
    )
    out = capsys.readouterr().out
    (line,) = [ln for ln in out.splitlines() if ln.startswith(("ok   reach", "WARN reach"))]
    # The nominal camera at 0.5 m sees +-0.326 m: 12.4 cm each side of a +-0.45 m bar is never seen.
    assert line.startswith("WARN reach") and "12.4 cm on the low side and 12.4 cm on the high side" in line, (
        out
    )
    assert rc == 0
    capsys.readouterr()
    nutsedge(["doctor", "--set", f'run.runs_dir="{tmp_path}"'])
    assert "ok   reach" in capsys.readouterr().out
