"""edge.logs: one JSON object per line, extras kept; a human form for terminals."""

from __future__ import annotations

import io
import json
import logging
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from edge.logs import setup_logging


@pytest.fixture
def restore_root() -> Iterator[None]:
    root = logging.getLogger()
    handlers, level = list(root.handlers), root.level
    yield
    root.handlers[:] = handlers
    root.setLevel(level)
    logging.captureWarnings(False)


def test_json_lines_with_extras(restore_root: None) -> None:
    out = io.StringIO()
    setup_logging("info", json=True, stream=out)
    log = logging.getLogger("edge.daemon")
    log.debug("not shown")
    log.info("target sent", extra={"target_id": 7, "x_cart_m": np.float32(0.25), "path": Path("/var/x")})
    try:
        raise RuntimeError("camera gone")
    except RuntimeError:
        log.exception("capture failed")
    lines = out.getvalue().splitlines()
    assert len(lines) == 2
    first = json.loads(lines[0])
    assert first["level"] == "info" and first["logger"] == "edge.daemon" and first["msg"] == "target sent"
    assert first["target_id"] == 7 and first["x_cart_m"] == pytest.approx(0.25) and first["path"] == "/var/x"
    assert first["ts"].endswith("Z") and "T" in first["ts"]
    second = json.loads(lines[1])
    assert second["level"] == "error" and "RuntimeError: camera gone" in second["exc"]


def test_human_form_and_replacing_the_handler(restore_root: None) -> None:
    first, second = io.StringIO(), io.StringIO()
    setup_logging("debug", json=True, stream=first)
    setup_logging("WARNING", json_lines=False, stream=second)  # replaces the first, does not add
    log = logging.getLogger("edge.link")
    log.info("hidden")
    log.warning("no heartbeat", extra={"seconds": 3})
    assert first.getvalue() == ""
    line = second.getvalue().strip()
    assert " WARNING edge.link: no heartbeat seconds=3" in line
    with pytest.raises(ValueError, match="log level"):
        setup_logging("loud")
