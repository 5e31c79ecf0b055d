"""The daemon's one TOML configuration, validated once into frozen dataclasses.

Every error names the key path, the value and what is allowed
(``camera.fps: must be > 0, got -2``). ``nutsedge config --default`` prints
:data:`DEFAULT_TOML`, the commented default; command-line flags override single keys with
``--set section.key=value`` (TOML syntax for the value).

The dataclasses and :data:`DEFAULT_TOML` are in :mod:`edge.config_schema`; this module reads,
type-checks and range-checks them, and re-exports them (``from edge.config import Config``).
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from pathlib import Path
from typing import Any

from edge.config_schema import (
    CENTRE_SOURCES,
    DEFAULT_TOML,
    LINK_MODES,
    PEAK_BLENDS,
    CameraConfig,
    Config,
    LinkConfig,
    LinkMode,
    ModelConfig,
    RerunConfig,
    RunConfig,
    ScoreThreshold,
    SimConfig,
    TargetsConfig,
)
from edge.toml_config import ConfigError, read_toml

MIN_FPS, MAX_FPS = 0.5, 240.0
MAX_FIRST_FRAME_TIMEOUT_S = 120.0
MAX_LATENCY_BUDGET_MS = 10_000.0
MAX_HEARTBEAT_TIMEOUT_S = 30.0
"""Upper bounds where a larger value would switch a fail-safe off (issue 13)."""


LINK_URL_FORMS = (
    '"sim" (the simulated autopilot on loopback)',
    "udpout:HOST:PORT (send to an autopilot or router at HOST:PORT)",
    "udpin:HOST:PORT (listen, e.g. udpin:0.0.0.0:14550)",
    "udp:HOST:PORT (pymavlink's older name of udpin)",
    "tcp:HOST:PORT (connect)",
    "tcpin:HOST:PORT (listen)",
    "/dev/DEVICE (a serial port, e.g. /dev/ttyACM0 or /dev/serial/by-id/...; speed from link.baud)",
)
"""The connection strings ``link.url`` accepts (a subset of pymavlink's that can send targets)."""

_NETWORK_SCHEMES = ("udpout", "udpin", "udp", "tcp", "tcpin")
MIN_BAUD = 1200
MAX_BAUD = 4_000_000


def link_url_problem(url: str) -> str | None:
    """What is wrong with a ``link.url`` connection string, or None when it has an accepted form.

    Only the form is checked: whether the host answers or the device exists is for
    ``nutsedge doctor`` and the start of ``nutsedge run``.
    """
    if url == "sim":
        return None
    if url.startswith("/dev/"):
        name = url.removeprefix("/dev/")
        if not name or name.endswith("/") or any(c in url for c in " ,:"):
            return "a serial port is a device path such as /dev/ttyACM0 (its speed is link.baud)"
        return None
    scheme, sep, rest = url.partition(":")
    if not sep or scheme not in _NETWORK_SCHEMES:
        return "not a connection string this daemon can use"
    host, sep, port = rest.rpartition(":")
    if not sep or not host or any(c.isspace() for c in host):
        return f"{scheme}: needs HOST:PORT"
    if not port.isdigit() or not 1 <= int(port) <= 65535:
        return f"{scheme}: the port must be a number in [1, 65535]"
    return None


def _check(ok: bool, key: str, value: Any, allowed: str) -> None:
    if not ok:
        raise ConfigError(f"{key}: must be {allowed}, got {value!r}")


def _coerce(key: str, value: Any, default: Any) -> Any:
    """Type-check one value against its default's type."""
    if isinstance(default, bool):
        _check(isinstance(value, bool), key, value, "true or false")
        return value
    if isinstance(default, int):
        _check(isinstance(value, int) and not isinstance(value, bool), key, value, "an integer")
        return value
    if isinstance(default, float):
        _check(isinstance(value, int | float) and not isinstance(value, bool), key, value, "a number")
        _check(math.isfinite(value), key, value, "a finite number (not nan or inf)")
        return float(value)
    if isinstance(default, tuple):
        _check(
            isinstance(value, list)
            and len(value) == len(default)
            and all(isinstance(v, int | float) and not isinstance(v, bool) for v in value),
            key,
            value,
            f"a list of {len(default)} numbers",
        )
        _check(all(math.isfinite(v) for v in value), key, value, "finite numbers (not nan or inf)")
        return tuple(float(v) for v in value)
    if isinstance(default, str) and key == "model.score_threshold":
        _check(
            value == "model"
            or (isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)),
            key,
            value,
            '"model" or a number in [0, 1]',
        )
        return value if value == "model" else float(value)
    _check(isinstance(value, str), key, value, "a string")
    return value


def _validate(cfg: Config) -> Config:
    c, s, m, t, lk, r, run = cfg.camera, cfg.sim, cfg.model, cfg.targets, cfg.link, cfg.rerun, cfg.run
    _check(c.width_px >= 16, "camera.width_px", c.width_px, ">= 16")
    _check(c.height_px >= 16, "camera.height_px", c.height_px, ">= 16")
    _check(MIN_FPS <= c.fps <= MAX_FPS, "camera.fps", c.fps, f"in [{MIN_FPS}, {MAX_FPS}]")
    _check(
        0 < c.fresh_frame_periods <= 1,
        "camera.fresh_frame_periods",
        c.fresh_frame_periods,
        "in (0, 1] (1 = always the newest frame)",
    )
    _check(
        0 < c.first_frame_timeout_s <= MAX_FIRST_FRAME_TIMEOUT_S,
        "camera.first_frame_timeout_s",
        c.first_frame_timeout_s,
        f"in (0, {MAX_FIRST_FRAME_TIMEOUT_S:g}]",
    )
    _check(c.source != "", "camera.source", c.source, "a source (see `nutsedge config --default`)")
    _check(
        0 < c.retry_initial_s <= c.retry_max_s,
        "camera.retry_initial_s",
        c.retry_initial_s,
        f"in (0, camera.retry_max_s={c.retry_max_s}]",
    )
    _check(s.speed_mps >= 0, "sim.speed_mps", s.speed_mps, ">= 0")
    _check(s.laps >= 0, "sim.laps", s.laps, ">= 0 (0 = until stopped)")
    _check(s.exposure_ms >= 0, "sim.exposure_ms", s.exposure_ms, ">= 0")
    _check(0 <= s.exposure_noise < 1, "sim.exposure_noise", s.exposure_noise, "in [0, 1)")
    _check(1 <= m.threads <= 64, "model.threads", m.threads, "in [1, 64]")
    if isinstance(m.score_threshold, float):
        _check(
            0 <= m.score_threshold <= 1,
            "model.score_threshold",
            m.score_threshold,
            '"model" or a number in [0, 1]',
        )
    _check(
        m.centre_source in CENTRE_SOURCES,
        "model.centre_source",
        m.centre_source,
        '"mean", "model", "decoder" or "peak"',
    )
    _check(0 <= m.peak_weight <= 1, "model.peak_weight", m.peak_weight, "in [0, 1] (1 = the peak itself)")
    _check(m.peak_blend in PEAK_BLENDS, "model.peak_blend", m.peak_blend, '"mean", "model" or "decoder"')
    _check(0 <= t.min_confidence <= 1, "targets.min_confidence", t.min_confidence, "in [0, 1]")
    _check(
        0 < t.latency_budget_ms <= MAX_LATENCY_BUDGET_MS,
        "targets.latency_budget_ms",
        t.latency_budget_ms,
        f"in (0, {MAX_LATENCY_BUDGET_MS:g}] (more would switch the stale-frame fail-safe off)",
    )
    _check(
        t.reach_y_m[0] < t.reach_y_m[1], "targets.reach_y_m", list(t.reach_y_m), "[low, high] with low < high"
    )
    _check(t.association_radius_m > 0, "targets.association_radius_m", t.association_radius_m, "> 0")
    _check(1 <= t.confirm_hits <= 10, "targets.confirm_hits", t.confirm_hits, "in [1, 10]")
    _check(-1 <= t.confirm_by_x_m <= 1, "targets.confirm_by_x_m", t.confirm_by_x_m, "in [-1, 1] m")
    _check(0 < t.central_off_centre <= 1, "targets.central_off_centre", t.central_off_centre, "in (0, 1]")
    _check(t.same_frame_merge_m >= 0, "targets.same_frame_merge_m", t.same_frame_merge_m, ">= 0 (0 = off)")
    _check(0 <= t.cut_margin_m <= 0.2, "targets.cut_margin_m", t.cut_margin_m, "in [0, 0.2] m (0 = off)")
    _check(
        0 <= t.sprayer_latency_ms <= 1000,
        "targets.sprayer_latency_ms",
        t.sprayer_latency_ms,
        "in [0, 1000] ms",
    )
    _check(t.fallback_speed_mps >= 0, "targets.fallback_speed_mps", t.fallback_speed_mps, ">= 0")
    _check(t.spray_radius_m > 0, "targets.spray_radius_m", t.spray_radius_m, "> 0")
    _check(lk.mode in LINK_MODES, "link.mode", lk.mode, '"targets" or "relay"')
    _check(1 <= lk.system_id <= 255, "link.system_id", lk.system_id, "in [1, 255]")
    _check(1 <= lk.relay_nozzles <= 16, "link.relay_nozzles", lk.relay_nozzles, "in [1, 16]")
    _check(
        0 < lk.heartbeat_timeout_s <= MAX_HEARTBEAT_TIMEOUT_S,
        "link.heartbeat_timeout_s",
        lk.heartbeat_timeout_s,
        f"in (0, {MAX_HEARTBEAT_TIMEOUT_S:g}] (more would switch the heartbeat fail-safe off)",
    )
    problem = link_url_problem(lk.url)
    if problem:
        raise ConfigError(
            f"link.url: {problem}, got {lk.url!r}; accepted forms: " + "; ".join(LINK_URL_FORMS)
        )
    _check(
        MIN_BAUD <= lk.baud <= MAX_BAUD,
        "link.baud",
        lk.baud,
        f"a serial line speed in [{MIN_BAUD}, {MAX_BAUD}]",
    )
    _check(1 <= r.jpeg_quality <= 100, "rerun.jpeg_quality", r.jpeg_quality, "in [1, 100]")
    _check(0 < r.image_scale <= 1, "rerun.image_scale", r.image_scale, "in (0, 1]")
    _check(r.image_every_n >= 1, "rerun.image_every_n", r.image_every_n, ">= 1")
    _check(r.rotate_mb > 0, "rerun.rotate_mb", r.rotate_mb, "> 0")
    _check(r.max_files >= 0, "rerun.max_files", r.max_files, ">= 0 (0 = keep all)")
    _check(r.min_free_mb > 0, "rerun.min_free_mb", r.min_free_mb, "> 0 (the journal needs the disk)")
    _check(
        r.max_total_mb >= r.rotate_mb,
        "rerun.max_total_mb",
        r.max_total_mb,
        f">= rerun.rotate_mb ({r.rotate_mb:g})",
    )
    from edge.recording import RerunSpecError, parse_rerun_spec  # cv2 and numpy: only when validating

    try:
        parse_rerun_spec(r.spec)
    except RerunSpecError as exc:
        raise ConfigError(f"rerun.spec: {exc}") from exc
    _check(run.max_frames >= 0, "run.max_frames", run.max_frames, ">= 0")
    return cfg


def from_dict(doc: dict[str, Any]) -> Config:
    """Build and validate a Config from parsed TOML; unknown sections and keys are errors."""
    sections: dict[str, type] = {
        "camera": CameraConfig,
        "sim": SimConfig,
        "model": ModelConfig,
        "targets": TargetsConfig,
        "link": LinkConfig,
        "rerun": RerunConfig,
        "run": RunConfig,
    }
    built: dict[str, Any] = {}
    for name, value in doc.items():
        if name not in sections:
            raise ConfigError(f"{name}: unknown section; allowed: {', '.join(sections)}")
        if not isinstance(value, dict):
            raise ConfigError(f"{name}: must be a table ([{name}]), got {value!r}")
        defaults = sections[name]()
        known = {f.name for f in dataclasses.fields(defaults)}
        kwargs = {}
        for key, v in value.items():
            if key not in known:
                raise ConfigError(f"{name}.{key}: unknown key; allowed: {', '.join(sorted(known))}")
            kwargs[key] = _coerce(f"{name}.{key}", v, getattr(defaults, key))
        built[name] = dataclasses.replace(defaults, **kwargs)
    return _validate(Config(**built))


def parse_override(text: str) -> tuple[str, str, Any]:
    """``section.key=value`` (value in TOML syntax, bare words taken as strings)."""
    if "=" not in text or "." not in text.split("=", 1)[0]:
        raise ConfigError(f"--set {text!r}: expected section.key=value, e.g. camera.fps=5")
    path, raw = text.split("=", 1)
    section, key = path.strip().split(".", 1)
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw
    return section, key, value


def load_config(path: str | Path | None = None, overrides: list[str] | None = None) -> Config:
    """Read the TOML file (or the defaults), apply ``--set`` overrides, validate."""
    doc: dict[str, Any] = {}
    if path is not None:
        p = Path(path)
        doc = read_toml(p, hint=f"; `nutsedge config --default > {p}` writes one")
    for text in overrides or []:
        section, key, value = parse_override(text)
        doc.setdefault(section, {})
        if not isinstance(doc[section], dict):
            raise ConfigError(f"{section}: must be a table")
        doc[section][key] = value
    return from_dict(doc)


__all__ = [
    "DEFAULT_TOML",
    "LINK_MODES",
    "LINK_URL_FORMS",
    "CameraConfig",
    "Config",
    "ConfigError",
    "LinkConfig",
    "LinkMode",
    "ModelConfig",
    "RerunConfig",
    "RunConfig",
    "ScoreThreshold",
    "SimConfig",
    "TargetsConfig",
    "from_dict",
    "link_url_problem",
    "load_config",
    "parse_override",
]
