"""The daemon's one TOML configuration, validated once into frozen dataclasses.

Every error names the key path, the value and what is allowed
(``camera.fps: must be > 0, got -2``). ``nutsedge config --default`` prints
:data:`DEFAULT_TOML`, the commented default; command-line flags override single keys with
``--set section.key=value`` (TOML syntax for the value).
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from edge.toml_config import ConfigError, read_toml

DEFAULT_TOML = """\
# nutsedge on-cart daemon configuration (`nutsedge run --config FILE`), as written by
# `nutsedge config --default > FILE`. Every key is optional; these are the defaults.

[camera]
# Where frames come from: "sim:default" (the bundled demo field) or "sim:PATH/field.json",
# a V4L2 device "/dev/video0" or index "0", "gst:PIPELINE", "rtsp://..." / "http://...",
# a video file, or a folder of images.
source = "sim:default"
# OpenCV FileStorage camera file from `nutsedge calib`; "" = nominal uncalibrated camera (warns).
calibration = ""
# With no calibration file: the nominal camera's distance ahead of the nozzle bar (cart x), m.
default_x_m = 0.3
width_px = 1200
height_px = 800
# The camera's frame rate, 0.5 to 240 (its frame period also bounds how long a frozen camera
# is tolerated). The loop takes the newest frame whenever it is ready (~15 fps on a
# 2-core CPU), so a faster camera means younger frames: at 30 fps a frame waits ~17 ms on
# average before inference takes it, at 10 fps ~50 ms.
fps = 30.0
# Reconnect back-off after the camera is lost, seconds (doubles up to the maximum).
retry_initial_s = 0.5
retry_max_s = 8.0
# A source that gives no decodable frame of the configured size this long after start is a
# start-up failure (exit 4), like a camera that does not open. At most 120 s.
first_frame_timeout_s = 10.0

[sim]
# The simulated camera over a field file: cart speed, where it starts, motion blur and
# exposure noise. "realtime = false" renders frames as fast as they are consumed (tests).
speed_mps = 1.0
start_x_m = 0.0
exposure_ms = 2.0
exposure_noise = 0.03
realtime = true
# How many times to drive the strip (0 = until stopped: a soak). With more than one lap the
# simulated autopilot does not score the sprays (its truth is one pass over the strip).
laps = 1

[model]
# ONNX model with the nutsedge contract; "" = the shipped edge model.
path = ""
threads = 2
# Detection score threshold; "model" = the threshold stored in the model's metadata.
score_threshold = "model"

[targets]
min_confidence = 0.5
# A frame older than this when its targets are ready sends nothing (at most 10 000 ms).
latency_budget_ms = 300.0
# Sprayer reach across the cart, metres (cart frame y), and how far behind the nozzle bar
# (negative x) a target is still worth sending.
reach_y_m = [-0.35, 0.35]
min_x_m = -0.02
# Two sightings closer than this on the ground are one plant.
association_radius_m = 0.04
# A plant is sent once confirmed: this many sightings, or one whole view whose centre lies in
# the inner part of the image (off-centre below central_off_centre: 0 = image centre, 1 = a
# corner), or once it is this close to the bar (cart x, m). 1 = send every first sighting.
confirm_hits = 2
confirm_by_x_m = 0.06
central_off_centre = 0.5
# Cart speed when the autopilot does not report one, m/s.
fallback_speed_mps = 1.0
spray_radius_m = 0.03

[link]
# The autopilot: "sim" (a simulated autopilot on loopback), "udpout:HOST:PORT",
# "udpin:HOST:PORT" (e.g. "udpin:0.0.0.0:14550"), "udp:HOST:PORT", "tcp:HOST:PORT",
# "tcpin:HOST:PORT", or a serial port "/dev/ttyACM0", "/dev/ttyUSB0", "/dev/serial/by-id/...".
url = "sim"
# Serial ports only: the line speed, bits/s (ArduPilot's TELEM ports default to 57600; a USB
# CDC port such as /dev/ttyACM0 ignores it).
baud = 57600
# "targets" (NUTSEDGE_SPRAY_TARGET messages) or "relay" (COMMAND_LONG per nozzle, ArduPilot).
mode = "targets"
# Relay mode: how many nozzles (relay instances 0..N-1) span targets.reach_y_m.
relay_nozzles = 8
signing_key = ""
system_id = 1
# No autopilot heartbeat for this long stops spraying (at most 30 s: more would switch the
# fail-safe off).
heartbeat_timeout_s = 3.0

[rerun]
# save:PATH | serve[:ADDR] | connect:URL | off | default (rotating .rrd under runs/)
spec = "default"
jpeg_quality = 75
image_scale = 0.5
# The camera image goes into the recording every n-th frame (detections, targets and timings
# every frame): each image costs a resize and a JPEG encode on the recorder's thread.
image_every_n = 1
# A new .rrd file every rotate_mb (64 MB: ~1.5 minutes at 15 processed frames/s), each a new
# file sink: the SDK's memory grows with a sink's life (edge/recording/writer.py). Keep at most
# max_files of them (0 = keep all; 60 files: ~1.5 hours).
rotate_mb = 64.0
max_files = 60
# The storage budget: the recording yields the disk to the target journal. Below min_free_mb
# free on the recording's file system it pauses (and resumes in a new file when there is room);
# its files together stay under max_total_mb (the oldest are deleted first). Free space is
# checked before every frame, the total before each new file and every 2 s. max_total_mb must
# be at least rotate_mb.
min_free_mb = 200.0
max_total_mb = 2000.0

[run]
runs_dir = "runs"
# Stop after this many frames (0 = run until SIGTERM or the end of the source).
max_frames = 0
log_json = true
"""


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


@dataclass(frozen=True)
class CameraConfig:
    source: str = "sim:default"
    calibration: str = ""
    default_x_m: float = 0.3
    width_px: int = 1200
    height_px: int = 800
    fps: float = 30.0
    retry_initial_s: float = 0.5
    retry_max_s: float = 8.0
    first_frame_timeout_s: float = 10.0


@dataclass(frozen=True)
class SimConfig:
    speed_mps: float = 1.0
    start_x_m: float = 0.0
    exposure_ms: float = 2.0
    exposure_noise: float = 0.03
    realtime: bool = True
    laps: int = 1


@dataclass(frozen=True)
class ModelConfig:
    path: str = ""
    threads: int = 2
    score_threshold: str | float = "model"


@dataclass(frozen=True)
class TargetsConfig:
    min_confidence: float = 0.5
    latency_budget_ms: float = 300.0
    reach_y_m: tuple[float, float] = (-0.35, 0.35)
    min_x_m: float = -0.02
    association_radius_m: float = 0.04
    confirm_hits: int = 2
    confirm_by_x_m: float = 0.06
    central_off_centre: float = 0.5
    fallback_speed_mps: float = 1.0
    spray_radius_m: float = 0.03


@dataclass(frozen=True)
class LinkConfig:
    url: str = "sim"
    baud: int = 57600
    mode: str = "targets"
    relay_nozzles: int = 8
    signing_key: str = ""
    system_id: int = 1
    heartbeat_timeout_s: float = 3.0


@dataclass(frozen=True)
class RerunConfig:
    spec: str = "default"
    jpeg_quality: int = 75
    image_scale: float = 0.5
    image_every_n: int = 1
    rotate_mb: float = 64.0
    max_files: int = 60
    min_free_mb: float = 200.0
    max_total_mb: float = 2000.0


@dataclass(frozen=True)
class RunConfig:
    runs_dir: str = "runs"
    max_frames: int = 0
    log_json: bool = True


@dataclass(frozen=True)
class Config:
    camera: CameraConfig = field(default_factory=CameraConfig)
    sim: SimConfig = field(default_factory=SimConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    targets: TargetsConfig = field(default_factory=TargetsConfig)
    link: LinkConfig = field(default_factory=LinkConfig)
    rerun: RerunConfig = field(default_factory=RerunConfig)
    run: RunConfig = field(default_factory=RunConfig)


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
    _check(t.fallback_speed_mps >= 0, "targets.fallback_speed_mps", t.fallback_speed_mps, ">= 0")
    _check(t.spray_radius_m > 0, "targets.spray_radius_m", t.spray_radius_m, "> 0")
    _check(lk.mode in ("targets", "relay"), "link.mode", lk.mode, '"targets" or "relay"')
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
