"""The daemon's configuration schema: its sections as frozen dataclasses, and the commented defaults.

:data:`DEFAULT_TOML` is what ``nutsedge config --default`` prints; every key it sets is a field
here with the same default. Keys that take one of a fixed set of values are ``Literal`` types
(``link.mode``, ``model.centre_source``, ``model.score_threshold``'s ``"model"``). Reading, type checks and range checks
(every error naming its key path) are in :mod:`edge.config`, which re-exports these names.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal, get_args

LinkMode = Literal["targets", "relay"]
"""``link.mode``: NUTSEDGE_SPRAY_TARGET messages, or one COMMAND_LONG relay per nozzle (ArduPilot)."""
LINK_MODES: tuple[LinkMode, ...] = get_args(LinkMode)

CentreSource = Literal["mean", "model", "decoder", "peak"]
"""``model.centre_source``: the mean of the model's centre head and the decoder (each alone where
the other has none), the head alone, the decoder alone, or the centre-map peak the detection
holds (else the mean) (edge.targets.spray_point_px)."""
CENTRE_SOURCES: tuple[CentreSource, ...] = get_args(CentreSource)

PeakBlend = Literal["mean", "model", "decoder"]
"""``model.peak_blend``: what the "peak" spray point is blended with (``peak_weight`` of the way
from it to the peak), and where a detection holds no peak: one of the other spray points."""
PEAK_BLENDS: tuple[PeakBlend, ...] = get_args(PeakBlend)

ScoreThreshold = Literal["model"] | float
"""``model.score_threshold``: a number in [0, 1], or "model" for the one the model file carries."""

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
# is tolerated). The loop takes the newest frame whenever it is ready (~15-25 fps on a
# 2-core CPU), so a faster camera means younger frames.
fps = 30.0
# A newest frame older than this many frame periods when the loop is ready is passed over for
# the next one (waited for until half a period after it is due, then the older one is taken; the
# period as measured between frames, so a camera slower than `fps` is waited for as it is): at
# 30 fps, 0.5 takes no frame that has already waited over ~17 ms, for a few ms of waiting. Over
# 0, at most 1; 1 = always the newest, never wait.
fresh_frame_periods = 0.5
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
# Where a plant's spray point comes from: "mean" = halfway between the model's centre head (when
# the file has one: a `centres` output) and the skeleton decoder's centre, either alone where the
# other has none (their errors partly cancel: edge/models/MODEL_CARD.md); "model" = the centre
# head alone (else the decoder); "decoder" = always the decoder; "peak" = peak_weight of the way
# from peak_blend's point to the peak of the model's plant-centre map that the detection holds (a
# file with a `centre_map` output: the peak inside its box nearest the box's centre, the one
# duplicate removal uses), peak_blend's point where it holds none. In a crowd the head's point drifts towards a
# neighbour; the map still peaks on the plant's own centre (edge/models/MODEL_CARD.md).
centre_source = "peak"
# "peak" only: 1 = the peak itself, 0 = the mean (0.75 chosen on replays of seven validation
# fields: as many hits as 1, a third fewer second targets).
peak_weight = 0.75
# "peak" only: the point blended with the peak, "mean", "model" (the centre head) or "decoder".
# "model" keeps the skeleton decoder out of the loop (the recorder's thread decodes the
# skeletons it draws): on seven validation fields in the real loop (2 runs each, 2026-12-21)
# 52 more hits of 1 012 plant passes at 2 m/s than "mean", the same at 1 m/s
# (edge/models/MODEL_CARD.md).
peak_blend = "model"

[targets]
# A track is sent once one of its sightings scored at least this; detections between the
# model's score threshold and this one still track a plant and place its centre, but send
# nothing (shipped model v9: 0.95, kept on seven validation fields: 0.9 gave 9 more hits of
# 5 373 plant passes at 1 m/s for 2 more false and 20 more second targets; edge/models/MODEL_CARD.md). At or under the score
# threshold it does nothing.
min_confidence = 0.95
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
# Also confirm a plant on the last view that can still send it in time: by the next frame it
# would be past the view's near edge, or too close to the bar for its target to arrive at the
# cart's speed and the loop's recent capture-to-target latency (edge/targets.py).
confirm_in_time = true
# What the sprayer adds after a target leaves the loop before herbicide lands (link, valve
# opening), ms: counted in confirm_in_time's latency. 0 counts the loop's latency alone.
sprayer_latency_ms = 20.0
# A new sighting this close (m) to a stronger sighting of the same frame is a piece of that
# plant detected apart (the spray aimed at the stronger one covers it): it starts no track.
# 0 = off. Keep it at most spray_radius_m, or close plants lose their own target.
same_frame_merge_m = 0.03
# A detection whose spray point lies within this ground distance (m, at the image centre's
# sampling) of the image border is a cut view, like one whose box touches the border: a plant's
# centre that close to the edge has leaves outside the frame, so the point is biased, and it only
# places a track until a better view comes (replayed drives of 8 fields at 1 m/s: a third fewer
# second targets, position p95 1.76 -> 1.47 cm, 13 more hits of 6 278; edge/targets.py).
# 0 = only boxes on the border.
cut_margin_m = 0.04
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


@dataclass(frozen=True)
class CameraConfig:
    source: str = "sim:default"
    calibration: str = ""
    default_x_m: float = 0.3
    width_px: int = 1200
    height_px: int = 800
    fps: float = 30.0
    fresh_frame_periods: float = 0.5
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
    score_threshold: ScoreThreshold = "model"
    centre_source: CentreSource = "peak"
    peak_weight: float = 0.75
    peak_blend: PeakBlend = "model"


@dataclass(frozen=True)
class TargetsConfig:
    min_confidence: float = 0.95
    latency_budget_ms: float = 300.0
    reach_y_m: tuple[float, float] = (-0.35, 0.35)
    min_x_m: float = -0.02
    association_radius_m: float = 0.04
    confirm_hits: int = 2
    confirm_by_x_m: float = 0.06
    central_off_centre: float = 0.5
    confirm_in_time: bool = True
    sprayer_latency_ms: float = 20.0
    same_frame_merge_m: float = 0.03
    cut_margin_m: float = 0.04
    fallback_speed_mps: float = 1.0
    spray_radius_m: float = 0.03


@dataclass(frozen=True)
class LinkConfig:
    url: str = "sim"
    baud: int = 57600
    mode: LinkMode = "targets"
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
