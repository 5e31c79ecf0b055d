"""`nutsedge train` on a cart (an `edge` install, no torch): the help says so and how to install it,
with a command that works outside a checkout too. torch is hidden from a child interpreter
(``sys.modules["torch"] = None`` makes every import of it fail, as on a cart)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
HIDE_TORCH = (
    "import sys; sys.modules['torch'] = None; from edge.cli import main; sys.exit(main(sys.argv[1:]))"
)


def nutsedge_without_torch(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-c", HIDE_TORCH, *args], cwd=REPO, capture_output=True, text=True, timeout=120
    )


def test_train_help_says_torch_is_missing_and_how_to_install_it() -> None:
    proc = nutsedge_without_torch("train", "--help")
    assert proc.returncode == 0, proc.stderr
    text = " ".join(proc.stdout.split())  # argparse wraps the epilog
    assert "torch is not installed" in text
    assert "pip install 'nutsedge[train]'" in text


@pytest.mark.parametrize(
    "args", [["train", "--config", "configs/tiny_test.toml"], ["export", "x", "--out", "m.onnx"]]
)
def test_a_torch_command_fails_with_the_install_hint(args: list[str]) -> None:
    proc = nutsedge_without_torch(*args)
    assert proc.returncode in (2, 3), proc.stderr
    assert "pip install 'nutsedge[train]'" in proc.stderr, proc.stderr


def test_with_torch_the_help_has_no_such_note() -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "edge.cli", "train", "--help"],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0 and "torch is not installed" not in proc.stdout
