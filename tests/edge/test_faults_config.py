"""Config faults (issue 8): every key of edge.config with a wrong-type value, a non-finite one,
and (where a range applies) an out-of-range one is refused with a ConfigError naming the key;
keys whose validity depends on the machine (files, devices, URLs) are refused at start with a
StartupError that names them, before anything is sent.

The keys are read from the dataclasses, so a new key without a case here fails
``test_every_key_has_a_case``.
"""

from __future__ import annotations

import dataclasses
import math
import re
from pathlib import Path
from typing import Any

import pytest
from _fault_rig import journal, make_daemon
from helpers.daemon import autopilot, started_autopilot

from edge.config import Config, ConfigError, load_config
from edge.parts import StartupError


def all_keys() -> dict[str, Any]:
    """``section.key`` -> default value, for every field of every section."""
    keys = {}
    for section in dataclasses.fields(Config):
        defaults = section.default_factory()  # type: ignore[misc]
        for f in dataclasses.fields(defaults):
            keys[f"{section.name}.{f.name}"] = getattr(defaults, f.name)
    return keys


KEYS = all_keys()


def wrong_type(default: Any) -> list[str]:
    """TOML values of the wrong type for a key with this default."""
    if isinstance(default, bool):
        return ['"yes"', "1"]
    if isinstance(default, int):
        return ['"3"', "1.5", "true"]
    if isinstance(default, float):
        return ['"fast"', "true", "[1.0]"]
    if isinstance(default, tuple):
        return ['"wide"', "[1.0]", "[1.0, 2.0, 3.0]", '[1.0, "x"]', "[true, 1.0]"]
    return ["5", "[1]", "{a = 1}"]


NON_FINITE = ["nan", "inf", "-inf"]

OUT_OF_RANGE: dict[str, list[str]] = {
    "camera.source": ['""'],
    "camera.width_px": ["8", "-1200"],
    "camera.height_px": ["8", "0"],
    "camera.fps": ["0", "-2.0", "0.1", "1000"],
    "camera.fresh_frame_periods": ["-0.1", "0", "1.5"],
    "camera.first_frame_timeout_s": ["0", "-1", "1e9"],
    "camera.retry_initial_s": ["0", "-1", "9.0"],  # > retry_max_s (8)
    "camera.retry_max_s": ["0.1"],  # < retry_initial_s (0.5)
    "sim.speed_mps": ["-1.0"],
    "sim.exposure_ms": ["-0.5"],
    "sim.exposure_noise": ["-0.1", "1.0"],
    "sim.laps": ["-1", "1.5", '"two"'],
    "rerun.image_every_n": ["0", "-2", "1.5"],
    "model.threads": ["0", "65"],
    "model.score_threshold": ['"high"', "1.5", "-0.1"],
    "model.centre_source": ['"box"', "1"],
    "model.peak_weight": ["-0.1", "1.5", '"half"'],
    "model.peak_blend": ['"peak"', '"head"', "1"],
    "targets.min_confidence": ["-0.1", "1.01"],
    "targets.latency_budget_ms": ["0", "-100", "1e9"],
    "targets.reach_y_m": ["[0.35, -0.35]", "[0.1, 0.1]"],
    "targets.association_radius_m": ["0", "-0.04"],
    "targets.confirm_hits": ["0", "11", "1.5"],
    "targets.confirm_by_x_m": ["-2", "1.5", '"near"'],
    "targets.central_off_centre": ["0", "1.2"],
    "targets.confirm_in_time": ['"yes"', "1"],
    "targets.same_frame_merge_m": ["-0.01", '"near"'],
    "targets.cut_margin_m": ["-0.01", "0.5", '"edge"'],
    "targets.sprayer_latency_ms": ["-1", "2000", '"fast"'],
    "targets.fallback_speed_mps": ["-1.0"],
    "targets.spray_radius_m": ["0", "-0.03"],
    "link.url": ['""', '"bogus"', '"udpout:127.0.0.1"', '"tcp::5760"', '"udpin:0.0.0.0:99999"', '"/dev/"'],
    "link.baud": ["0", "-57600", "300", "10000000"],
    "link.mode": ['"sprinkler"', '"Targets"'],
    "link.system_id": ["0", "256"],
    "link.heartbeat_timeout_s": ["0", "-3", "1e9", "30.5"],
    "link.relay_nozzles": ["0", "17"],
    "rerun.spec": ['"bogus"', '"save:"', '"serve:99999"'],
    "rerun.jpeg_quality": ["0", "101"],
    "rerun.image_scale": ["0", "1.5"],
    "rerun.rotate_mb": ["0", "-1"],
    "rerun.max_files": ["-1"],
    "rerun.min_free_mb": ["0", "-5"],
    "rerun.max_total_mb": ["0", "10"],  # < rotate_mb (64)
    "run.max_frames": ["-1"],
}

# Keys whose validity depends on this machine: an invalid value -> what the StartupError says.
STARTUP_CHECKED: dict[str, tuple[str, str]] = {
    "camera.source": ('"/nonexistent/video0.mp4"', r"^camera: .*no such file, folder or device"),
    "camera.calibration": ('"/nonexistent/camera.yaml"', r"^camera calibration: "),
    "model.path": ('"/nonexistent/model.onnx"', r"^model: .*no such model file"),
    "link.url": ('"/dev/nutsedge-no-such-tty"', r"^link /dev/nutsedge-no-such-tty: .*cannot open"),
}

ANY_VALUE_OF_ITS_TYPE = {
    # Where any value of the right type is valid; the reason is beside each.
    "camera.default_x_m": "the nominal camera may sit anywhere along the cart",
    "sim.start_x_m": "the simulator may start anywhere on the field",
    "sim.realtime": "a bool",
    "targets.min_x_m": "targets behind the nozzle bar are a choice",
    "link.signing_key": "a path, checked at start (test_a_bad_signing_key_is_a_startup_error)",
    "run.runs_dir": "a path, created by `nutsedge run`",
    "run.log_json": "a bool",
}


def test_every_key_has_a_case() -> None:
    uncovered = set(KEYS) - set(OUT_OF_RANGE) - set(STARTUP_CHECKED) - set(ANY_VALUE_OF_ITS_TYPE)
    assert not uncovered, f"keys with no invalid-value case: {sorted(uncovered)}"
    assert not (set(OUT_OF_RANGE) | set(STARTUP_CHECKED) | set(ANY_VALUE_OF_ITS_TYPE)) - set(KEYS)


def cases() -> list[tuple[str, str]]:
    out = []
    for key, default in KEYS.items():
        out += [(key, v) for v in wrong_type(default)]
        if isinstance(default, float | tuple) or key == "model.score_threshold":
            out += [(key, v if not isinstance(default, tuple) else f"[{v}, 1.0]") for v in NON_FINITE]
        out += [(key, v) for v in OUT_OF_RANGE.get(key, [])]
    return out


@pytest.mark.parametrize(("key", "value"), cases())
def test_an_invalid_value_is_a_config_error_naming_the_key(key: str, value: str, tmp_path: Path) -> None:
    with pytest.raises(ConfigError) as caught:
        load_config(None, [f"{key}={value}"])
    assert key in str(caught.value), str(caught.value)
    # The same through a TOML file.
    section, name = key.split(".")
    path = tmp_path / "nutsedge.toml"
    path.write_text(f"[{section}]\n{name} = {value}\n")
    with pytest.raises(ConfigError, match=re.escape(key)):
        load_config(path)


def test_the_defaults_and_the_boundaries_are_valid() -> None:
    """The control for the cases above: the edges of every range are accepted."""
    cfg = load_config(
        None,
        [
            "camera.width_px=16",
            "camera.retry_initial_s=8.0",
            "sim.speed_mps=0",
            "sim.laps=0",
            "sim.exposure_noise=0.0",
            "model.threads=64",
            "model.score_threshold=1",
            "targets.min_confidence=1.0",
            "link.system_id=255",
            "link.baud=1200",
            "link.heartbeat_timeout_s=30",
            "targets.latency_budget_ms=10000",
            "camera.fps=240",
            "camera.first_frame_timeout_s=120",
            "camera.fresh_frame_periods=1",
            "rerun.max_total_mb=64",
            "rerun.jpeg_quality=100",
            "rerun.image_scale=1.0",
            "rerun.max_files=0",
            'rerun.spec="off"',
        ],
    )
    assert cfg.camera.width_px == 16 and cfg.model.score_threshold == 1.0
    assert math.isfinite(cfg.targets.latency_budget_ms)


@pytest.mark.parametrize("key", list(STARTUP_CHECKED))
def test_a_value_this_machine_lacks_is_a_startup_error(edge_model: Path, tmp_path: Path, key: str) -> None:
    value, message = STARTUP_CHECKED[key]
    d = make_daemon(edge_model, tmp_path, f"{key}={value}")
    with pytest.raises(StartupError, match=message):
        d.run()
    assert journal(tmp_path).entries == []
    assert started_autopilot(d) is None or autopilot(d).received("NUTSEDGE_SPRAY_TARGET") == []


def test_a_bad_signing_key_is_a_startup_error(edge_model: Path, tmp_path: Path) -> None:
    d = make_daemon(edge_model, tmp_path, 'link.signing_key="/nonexistent/mavlink.key"')
    with pytest.raises(StartupError, match=r"signing key"):
        d.run()


def test_a_bad_signing_key_is_refused_before_anything_is_sent(edge_model: Path, tmp_path: Path) -> None:
    """Whatever the exception type, a bad key never lets a target out."""
    d = make_daemon(edge_model, tmp_path, 'link.signing_key="/nonexistent/mavlink.key"')
    with pytest.raises(Exception, match=r"signing key"):
        d.run()
    assert d.parts.link is None
    assert journal(tmp_path).entries == []
