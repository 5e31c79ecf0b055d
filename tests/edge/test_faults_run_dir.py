"""The run folder (issue 13): a path that is a file, cannot be created or is read-only exits 2
with a message (before: a traceback, exit 1); a folder holding an earlier run is refused unless
``--continue`` (before: the recording and summary were overwritten, the journal appended to)."""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import pytest
from _fault_rig import journal, make_daemon, overrides

from edge.cli_run import run_main


def run_args(model: Path, run_dir: Path, *extra: str) -> list[str]:
    args = ["--run-dir", str(run_dir), *extra]
    for o in overrides(model, run_dir, "run.max_frames=2"):
        args += ["--set", o]
    return args


@pytest.mark.parametrize("kind", ["a file", "under a file"])
def test_a_run_dir_that_cannot_be_a_folder_exits_2(
    edge_model: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], kind: str
) -> None:
    (tmp_path / "file").write_text("x")
    run_dir = tmp_path / "file" if kind == "a file" else tmp_path / "file" / "run"
    assert run_main(run_args(edge_model, run_dir)) == 2
    err = capsys.readouterr().err
    expected = "exists and is not a folder" if kind == "a file" else "cannot create or write there"
    assert f"--run-dir {run_dir}: {expected}" in err, err


def test_a_read_only_run_dir_exits_2(
    edge_model: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    mount = tmp_path / "ro"
    mount.mkdir()
    if shutil.which("mount") is None:
        pytest.skip("no `mount` command to make a read-only file system")
    made = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", "ro,size=1m", "tmpfs", str(mount)], capture_output=True, text=True
    )
    if made.returncode != 0:
        pytest.skip(f"cannot mount a read-only tmpfs here (needs root): {made.stderr.strip()}")
    try:
        assert run_main(run_args(edge_model, mount / "run")) == 2
        assert "cannot create or write there (Read-only file system)" in capsys.readouterr().err
    finally:
        subprocess.run(["umount", "-l", str(mount)], capture_output=True)


def test_a_run_dir_with_an_earlier_run_is_refused_unless_continued(
    edge_model: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    run_dir = tmp_path / "run"
    first = make_daemon(edge_model, run_dir, "run.max_frames=2").run()
    assert first["targets_sent"] > 0
    recording = sorted(run_dir.glob("rec-*.rrd"))
    before = {p.name: p.read_bytes() for p in recording}
    lines_before = len(journal(run_dir).entries)
    assert run_main(run_args(edge_model, run_dir)) == 2
    err = capsys.readouterr().err
    assert "holds an earlier run (targets.jsonl, summary.json, rec-000.rrd)" in err and "--continue" in err, (
        err
    )
    assert {p.name: p.read_bytes() for p in recording} == before and len(
        journal(run_dir).entries
    ) == lines_before
    # --continue: the journal grows, the earlier recording is left as it was, a new file is added.
    assert run_main([*run_args(edge_model, run_dir), "--continue"]) == 0
    after = journal(run_dir).entries
    assert len(after) > lines_before and [e["seq"] for e in after] == list(range(len(after)))
    assert {p.name: p.read_bytes() for p in recording} == before
    assert (run_dir / "rec-001.rrd").is_file()
    assert json.loads((run_dir / "summary.json").read_text())["recording"] == [str(run_dir / "rec-001.rrd")]
