"""Fixtures of the edge tests. MAVLink ones are named mavlink_*."""

from __future__ import annotations

import importlib.metadata
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
MAVPROXY_VERSION = "1.8.75"
"""The MAVProxy these tests were written against; it is installed with --no-deps, so its few
runtime needs are named here: pymavlink (the project's own version) and pyserial."""


@pytest.fixture(scope="session")
def mavlink_dialect_cache(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A fresh cache folder for the generated dialect (so the tests also cover generation)."""
    return tmp_path_factory.mktemp("mavlink-dialect")


@pytest.fixture
def mavlink_key(tmp_path: Path) -> tuple[Path, bytes]:
    """A valid signing key file (32 random bytes, mode 0600) and its bytes."""
    from edge.mavlink.signing import write_signing_key

    path = tmp_path / "mavlink.key"
    return path, write_signing_key(path)


def _mavproxy_venv_dir() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    version = importlib.metadata.version("pymavlink")
    return Path(base) / "nutsedge-test" / f"mavproxy-venv-{MAVPROXY_VERSION}-pymavlink-{version}"


@pytest.fixture(scope="session")
def mavlink_mavproxy() -> Path:
    """Path of ``mavproxy.py`` in MAVProxy's own venv, created once under the user cache.

    MAVProxy declares opencv-python, matplotlib, vtk... which a router does not need (and
    opencv-python would clash with the project's headless OpenCV), so it goes into its own venv
    with ``--no-deps`` plus pymavlink and pyserial. Skips, saying why, when the venv cannot be
    made (no registry reachable) or MAVProxy does not start.
    """
    venv = _mavproxy_venv_dir()
    mavproxy = venv / "bin" / "mavproxy.py"
    if not (venv / ".complete").is_file():
        shutil.rmtree(venv, ignore_errors=True)
        venv.parent.mkdir(parents=True, exist_ok=True)
        steps = [
            [sys.executable, "-m", "venv", str(venv)],
            [
                str(venv / "bin" / "python"),
                "-m",
                "pip",
                "install",
                "--quiet",
                "--disable-pip-version-check",
                "--no-deps",
                f"MAVProxy=={MAVPROXY_VERSION}",
                f"pymavlink=={importlib.metadata.version('pymavlink')}",
                "pyserial",
            ],
        ]
        for cmd in steps:
            run = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
            if run.returncode != 0:
                pytest.skip(
                    f"cannot create MAVProxy's venv at {venv}: `{' '.join(cmd)}` exited {run.returncode}: "
                    f"{(run.stderr or run.stdout).strip()[-500:]}"
                )
        (venv / ".complete").touch()
    check = subprocess.run(
        [str(venv / "bin" / "python"), str(mavproxy), "--version"], capture_output=True, text=True, timeout=60
    )
    if check.returncode != 0:
        pytest.skip(f"MAVProxy in {venv} does not start: {(check.stderr or check.stdout).strip()[-500:]}")
    return mavproxy


def _tiny_edge_model(out: Path, *, centre_head: bool) -> Path:
    """A tiny randomly initialised Mask R-CNN exported with the nutsedge contract (192x128 input,
    always 5 detections); with ``centre_head`` its centre logits layer is random, so its centres
    are not the boxes' centres."""
    import torch
    from helpers.tiny_model import tiny_config

    from export.pipeline import export_model
    from train.model.builders import build_model

    torch.set_num_threads(1)
    torch.manual_seed(0)
    cfg = tiny_config(
        detections_per_img=5,
        box_score_thresh=0.0,  # always emit detections_per_img, whatever the random weights say
        input_width_px=192,
        input_height_px=128,
        centre_head=centre_head,
    )
    model = build_model(cfg.model).eval()
    if centre_head:
        torch.nn.init.normal_(model.roi_heads.centre_predictor.logits.weight, std=0.5)
    export_model(
        model=model,
        config=cfg,
        config_dict=cfg.to_dict(),
        out=out,
        evaluation={"note": "random weights, for tests"},
        code_version="test",
        score_threshold=0.0,
    )
    return out


@pytest.fixture(scope="session")
def edge_model(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The tiny model of the daemon tests: it checks the daemon's plumbing and fail-closed rules,
    not detection quality."""
    return _tiny_edge_model(tmp_path_factory.mktemp("edge-model") / "tiny.onnx", centre_head=False)


@pytest.fixture(scope="session")
def edge_model_centres(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """``edge_model`` with the centre head (a fifth output ``centres``)."""
    return _tiny_edge_model(
        tmp_path_factory.mktemp("edge-model-centres") / "tiny_centres.onnx", centre_head=True
    )
