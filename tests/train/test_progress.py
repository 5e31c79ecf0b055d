"""Progress lines: rewritten in place on a terminal, whole lines (no carriage returns) in a log;
the training ETA counts only the steps this run will take (``--max-steps``)."""

from __future__ import annotations

import io
import json
import re
from pathlib import Path

import pytest

from edge.cli import main as nutsedge
from train.progress import Progress, ProgressLine

SHIPPED_MODEL = Path(__file__).resolve().parents[2] / "edge" / "models" / "nutsedge_edge.onnx"


class Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_progress_into_a_log_writes_whole_lines_without_carriage_returns() -> None:
    log = io.StringIO()
    with Progress(5, "synth", stream=log, min_interval_s=0.0) as bar:
        for _ in range(5):
            bar.update(1, loss=0.5)
    text = log.getvalue()
    assert "\r" not in text
    lines = text.splitlines()
    assert len(lines) == 6 and lines[-1].startswith("synth [########################] 5/5")
    assert text.endswith("\n")


def test_progress_on_a_terminal_rewrites_one_line() -> None:
    term = Terminal()
    with Progress(3, "synth", stream=term, min_interval_s=0.0) as bar:
        for _ in range(3):
            bar.update(1)
    text = term.getvalue()
    assert text.count("\r") == 4 and text.count("\n") == 1 and text.endswith("\n")


def test_progress_line_into_a_log_has_no_carriage_returns() -> None:
    log = io.StringIO()
    bar = ProgressLine(stream=log, min_interval_s=0.0)
    for step in (1, 2):
        bar.update(stage="s1", step=step, total=2, losses={"loss": 1.0}, images=4)
    bar.close()
    assert "\r" not in log.getvalue() and len(log.getvalue().splitlines()) == 2


def eta_minutes(line: str) -> float:
    m = re.search(r"eta (\d+)m", line)
    assert m, line
    return float(m.group(1))


def test_eta_counts_only_the_steps_max_steps_leaves() -> None:
    """Same rate, same stage of 100 000 steps: stopping after 10 more steps (--max-steps 10,
    resumed at step 500) gives an ETA of those 10, and says where it stops."""
    full, capped = io.StringIO(), io.StringIO()
    for stream, left in ((full, None), (capped, 10)):
        bar = ProgressLine(stream=stream, min_interval_s=0.0)
        bar._t0 -= 100.0  # 100 s for 400 images: 4 img/s, 1 s a step of 4
        bar._images = 396
        bar.update(stage="s1", step=500, total=100_000, losses={"loss": 1.0}, images=4, steps_left=left)
    assert eta_minutes(full.getvalue()) == pytest.approx(99_500 / 60, rel=0.01)
    assert "eta 10s" in capped.getvalue()
    assert "(stops at 510)" in capped.getvalue() and "stops at" not in full.getvalue()


def test_eval_shows_progress(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from helpers.small_set import small_synth_set

    annotations = small_synth_set(tmp_path, n_images=3, size_wh=(256, 192), density_per_mpx=(40, 80))
    out = tmp_path / "eval.json"
    data = str(annotations)
    assert nutsedge(["eval", str(SHIPPED_MODEL), "--data", data, "--out", str(out), "--threads", "1"]) == 0
    err = capsys.readouterr().err
    assert "eval [" in err and "3/3" in err and "\r" not in err, err  # pytest's capture is not a TTY
    assert json.loads(out.read_text())
    assert nutsedge(["eval", str(SHIPPED_MODEL), "--data", data, "--no-progress", "--limit", "1"]) == 0
    assert "eval [" not in capsys.readouterr().err
