"""From plant centres on the ground to spray targets: odometry, association, filtering.

Consecutive frames overlap, so a plant is seen several times. Every sighting is put into an
odometry frame (x_odom = x_cart + distance travelled at capture time; the cart drives along +x
of its own frame), where a plant stands still; a sighting within ``radius_m`` of a live track is
that track (nearest first, one sighting per track and frame), anything else is a new plant with
a new target id.

A sighting whose box touches the image's edge (``truncated``: part of the plant is out of view,
so its centre is biased) counts only until the track has a whole one: the track's estimate is
the median of its whole sightings when it has any. Its bias is up to about half a plant
(measured on the demo field at 0.5 m/s: 3-7 cm, along the cut), so a pair where the sighting is
cut, or the track has only cut views, is matched within ``truncated_radius_m`` (default 2.5 ×
``radius_m``) instead: otherwise a plant entering at the top edge and leaving at the bottom got
three targets, two of them 3-7 cm off. A sighting whose centre lies within the daemon's
``targets.cut_margin_m`` of the border is cut too, whatever its box: a plant entering the
frame is often found by a part of it whose box stops short of the border, and that first view
(4-9 cm off, measured in real-time drives of the demo field) made the track's estimate and sent
the plant's next, whole views to a second track (replays of 30 fps lockstep drives with
real-time frame gaps, v4, 8 fields × 3 phases × 5 frame patterns, 6 278 plant passes at 1 m/s:
second targets 201 to 134, false targets 158 to 149, position p95 1.76 to 1.47 cm, 13 more
hits; at 2 m/s 88 to 79 second targets and 10 more hits).

Views are not equal (measured lockstep, benchmarks/bench_centres.py, shipped model, demo field
at 1 m/s): whole views p95 1.4 cm, those whose centre lies in the inner half of the image
(``off_centre`` < ``central_off_centre``) 1.1 cm, cut views 5.0 cm; and the targets that carried
the loop's p95 to 4-5 cm were single peripheral views: a plant part detected apart, or a
second track on a plant cut by the edge. So a track's estimate is the median of its best tier
of views (central and whole, else whole, else all), and a track is *confirmed*, and only then
sent, once it has ``confirm_hits`` sightings, or one central whole view, or when its plant is
about to reach the bar (x ≤ ``confirm_by_x_m`` in the cart frame), or when no later view can
send it in time (x ≤ the frame's ``send_by_x_m``): one stray view far from the image centre
sends nothing while another view can still come.

``send_by_x_m`` is the daemon's (:func:`send_by_x_m`): where the plant must be now so that the
next frame still sees it and its target still arrives before the bar reaches it, i.e. the view's
near edge on the ground, or the spray radius plus the cart's travel over the loop's recent
capture-to-target latency, whichever is further forward, plus the cart's travel to the next
frame. Without it a plant held for its second view at 2 m/s could get it too late: replayed
2 m/s drives of seven validation fields at 5-15 frames/s with each frame's latency counted
(runs/s19/late_replay.py, v9, 5 345 plant passes): late targets 59 -> 42, 18 more hits, no
more false or second targets; at 1 m/s 2 more hits of 5 373 for one more second target.

``send_by_x_m``'s latency also counts the sprayer's own (``targets.sprayer_latency_ms``, 20 ms:
its valve opens that long after the target leaves the loop). Without it a target that arrived as
the bar reached the plant's near edge opened the valve only past the plant's centre at 2 m/s
(4 cm of travel in 20 ms against a 3 cm spray radius): 2 m/s misses on the test fields with the
target within 0.5 cm of the plant and the spray ending 0-2 cm short of its centre.

The model sometimes detects one plant twice in a frame (a leaf group apart from the rest), and
one sighting per track and frame left the second piece to start a track of its own: on the hard
field at 1 m/s, 10 of 44 plants got a second target 1-6 cm from the first (1.24 targets per
plant). So an unmatched sighting within ``same_frame_merge_m`` of a stronger sighting of the
same frame (one that matched a track, or a more confident new one) starts no track. The daemon
uses the spray radius (3 cm): a piece that close is covered by the spray aimed at the other.
Measured lockstep (benchmarks/bench_centres.py, v2.1, 1 m/s): at 3 cm the hard field's
duplicates fell from 10 to 5 (1.24 to 1.12 targets per plant) with every plant still tracked on
four fields; at 4 cm to 2, but field-own lost a plant that stood within 4 cm of another.

A confirmed track is sent at its first confirmed sighting, at each later sighting until one send
went out (a first try dropped for a stale frame, low confidence or a link down must not lose the
plant), and again (same id, flag UPDATE) only if its estimate moves by more than ``update_move_m``. It is
forgotten once the cart has left it behind (``forget_behind_m`` behind the nozzle bar).
"""

from __future__ import annotations

import bisect
import dataclasses
import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from edge.centre_map import claimed_peak

if TYPE_CHECKING:
    from edge.config_schema import CentreSource, PeakBlend, TargetsConfig


class Odometer:
    """Distance travelled (m) as a function of monotonic time, from reported speeds."""

    def __init__(self, *, history: int = 4096):
        self._t_ns: deque[int] = deque(maxlen=history)
        self._s_m: deque[float] = deque(maxlen=history)
        self._speed = 0.0

    def advance(self, t_mono_ns: int, speed_mps: float) -> None:
        """Integrate the previous speed up to ``t_mono_ns``, then use ``speed_mps`` from there."""
        if self._t_ns and t_mono_ns <= self._t_ns[-1]:
            self._speed = speed_mps
            return
        s = self._s_m[-1] + self._speed * (t_mono_ns - self._t_ns[-1]) / 1e9 if self._t_ns else 0.0
        self._t_ns.append(t_mono_ns)
        self._s_m.append(s)
        self._speed = speed_mps

    def at(self, t_mono_ns: int) -> float:
        """Distance at ``t_mono_ns`` (interpolated; extrapolated with the last speed)."""
        if not self._t_ns:
            return 0.0
        if t_mono_ns >= self._t_ns[-1]:
            return self._s_m[-1] + self._speed * (t_mono_ns - self._t_ns[-1]) / 1e9
        ts = list(self._t_ns)
        i = bisect.bisect_right(ts, t_mono_ns)
        if i == 0:
            return self._s_m[0]
        t0, t1 = ts[i - 1], ts[i]
        s0, s1 = self._s_m[i - 1], self._s_m[i]
        return s0 + (s1 - s0) * (t_mono_ns - t0) / max(t1 - t0, 1)

    @property
    def speed_mps(self) -> float:
        return self._speed


EDGE_MARGIN_PX = 2.0


def box_touches_edge(box_xyxy_px: tuple[float, float, float, float], image_wh: tuple[int, int]) -> bool:
    """Whether a detection box lies within ``EDGE_MARGIN_PX`` of the image's border (the plant
    is probably cut off there)."""
    x0, y0, x1, y1 = box_xyxy_px
    w, h = image_wh
    m = EDGE_MARGIN_PX
    return x0 <= m or y0 <= m or x1 >= w - 1 - m or y1 >= h - 1 - m


def centre_near_edge(centre_uv_px: tuple[float, float], image_wh: tuple[int, int], margin_px: float) -> bool:
    """Whether a plant's centre lies within ``margin_px`` of the image's border: its leaves reach
    past the frame even where the detection's box stops short of the border (the model found
    only the part in view), so its centre is biased like a cut view's. All four borders: a plant
    this close to a side border is cut in every view of its pass, and its track keeps the wider
    gate of cut views throughout. ``margin_px`` 0 is off."""
    u, v = centre_uv_px
    w, h = image_wh
    return margin_px > 0 and min(u, v, w - 1 - u, h - 1 - v) < margin_px


@dataclass(frozen=True)
class Sighting:
    """One decoded plant of one frame, on the ground in the cart frame at capture time."""

    x_cart_m: float
    y_cart_m: float
    confidence: float
    radius_m: float
    frame_index: int
    t_capture_ns: int
    truncated: bool = False
    off_centre: float = 0.0
    """Distance of the centre from the image centre over the half-diagonal (0 centre, 1 corner)."""


def off_centre(centre_uv_px: tuple[float, float], image_wh: tuple[int, int]) -> float:
    """:attr:`Sighting.off_centre` of a pixel."""
    w, h = image_wh
    return float(math.hypot(centre_uv_px[0] - w / 2, centre_uv_px[1] - h / 2) / (0.5 * math.hypot(w, h)))


def plant_centres_px(
    centres_px: Sequence[tuple[float, float] | None], boxes_xyxy_px: Sequence[Sequence[float]]
) -> npt.NDArray[np.float64]:
    """[N, 2] (u, v) frame px: each decoded plant centre, or its box's centre where the decoder
    found none."""
    return np.array(
        [
            c if c is not None else ((b[0] + b[2]) / 2, (b[1] + b[3]) / 2)
            for c, b in zip(centres_px, boxes_xyxy_px, strict=True)
        ],
        np.float64,
    ).reshape(-1, 2)


def spray_point_px(
    head_px: tuple[float, float] | None,
    decoded_px: tuple[float, float] | None,
    source: CentreSource,
    peak_px: tuple[float, float] | None = None,
    peak_weight: float = 1.0,
    blend: PeakBlend = "mean",
) -> tuple[float, float] | None:
    """A plant's spray point (frame px) under ``model.centre_source``: "mean" halfway between the
    centre head's point and the skeleton decoder's, "model" the head's, "decoder" the decoder's,
    "peak" ``peak_weight`` of the way from ``blend``'s point (``model.peak_blend``: one of the
    other three) to the centre-map peak the detection holds (``peak_px``:
    :func:`claimed_peaks_px`), ``blend``'s point where it holds none; whichever exists where the
    chosen one is missing (a file without the head, a mask with no skeleton). The mean is the default. The head alone is the more precise at p50 (own test set,
    v5: 2.8 px against 7.5) and takes the decoder off the capture-to-target path (~8 ms in the
    real loop), but its tail is the longer (p95 46.3 px against 43.0), and in the real loop over
    the four test fields (2 repeats, 2026-12-21) it hit 409 of 416 plant passes at 1 m/s where the
    mean hit 412 (edge/models/MODEL_CARD.md, "Spray point"). In a crowd the head's point (and so
    the mean) drifts towards a neighbour while the map still peaks on the plant's own centre
    (runs/s19/centre_rules.py, v9 on ds-v2-val: head > 30 px off for 23 % of the plants, the held
    peak for 12 %)."""
    if source == "peak":
        rest = spray_point_px(head_px, decoded_px, blend)
        if peak_px is None:
            return rest
        if rest is None or peak_weight >= 1.0:
            return peak_px
        w = peak_weight
        return (w * peak_px[0] + (1 - w) * rest[0], w * peak_px[1] + (1 - w) * rest[1])
    if source == "decoder" or head_px is None:
        return decoded_px if decoded_px is not None else head_px
    if source == "model" or decoded_px is None:
        return head_px
    return ((head_px[0] + decoded_px[0]) / 2, (head_px[1] + decoded_px[1]) / 2)


def needs_decoder(
    head_px: tuple[float, float] | None,
    peak_px: tuple[float, float] | None,
    source: CentreSource,
    peak_weight: float = 1.0,
    blend: PeakBlend = "mean",
) -> bool:
    """Whether :func:`spray_point_px` needs the skeleton decoder's point for this detection: not
    for the peak itself (``peak_weight`` 1, a peak held), nor where the point it uses is the centre
    head's and the detection has one."""
    if source == "peak":
        if peak_px is not None and peak_weight >= 1.0:
            return False
        source = blend
    return not (source == "model" and head_px is not None)


def claimed_peaks_px(
    boxes_xyxy_px: Sequence[tuple[float, float, float, float]], peaks_uv_px: npt.NDArray[np.float64] | None
) -> list[tuple[float, float] | None]:
    """Each detection's centre-map peak (edge.centre_map.claimed_peak: inside its box, nearest the
    box's centre), None where it holds none or the file has no map (``peaks_uv_px`` None)."""
    if peaks_uv_px is None or len(peaks_uv_px) == 0:
        return [None] * len(boxes_xyxy_px)
    out: list[tuple[float, float] | None] = []
    for box in boxes_xyxy_px:
        k = claimed_peak(box, peaks_uv_px)
        out.append(None if k < 0 else (float(peaks_uv_px[k, 0]), float(peaks_uv_px[k, 1])))
    return out


def describe_centre_source(
    source: CentreSource,
    *,
    has_head: bool,
    has_map: bool = False,
    peak_weight: float = 1.0,
    blend: PeakBlend = "mean",
) -> str:
    """Where the spray points of a file with (``has_head``) or without a centre head, with
    (``has_map``) or without a centre map, come from."""
    if source == "peak":
        rest = describe_centre_source(blend, has_head=has_head)
        if not has_map:
            return rest
        if peak_weight >= 1.0:
            return f"the centre map's peak each detection holds, else {rest}"
        return f"{peak_weight:g} of the way from {rest} to the centre map's peak each detection holds"
    if not has_head or source == "decoder":
        return "the skeleton decoder"
    return "the centre head" if source == "model" else "the mean of the centre head and the skeleton decoder"


def grounded_sightings(
    *,
    ground_cart_m: npt.NDArray[np.float64],
    centres_px: npt.NDArray[np.float64],
    confidences: Sequence[float],
    boxes_xyxy_px: Sequence[tuple[float, float, float, float]],
    image_wh: tuple[int, int],
    radius_m: float,
    frame_index: int,
    t_capture_ns: int,
    cut_margin_px: float = 0.0,
) -> tuple[list[int], list[Sighting]]:
    """The detections whose centre reaches the ground (a finite ``ground_cart_m`` [N, 2] row) as
    sightings, with their detection indices. A sighting is ``truncated`` when its box touches the
    border or its centre lies within ``cut_margin_px`` of it."""
    grounded = [k for k, g in enumerate(ground_cart_m) if np.all(np.isfinite(g))]
    uv = [(float(centres_px[k][0]), float(centres_px[k][1])) for k in grounded]
    sightings = [
        Sighting(
            x_cart_m=float(ground_cart_m[k][0]),
            y_cart_m=float(ground_cart_m[k][1]),
            confidence=confidences[k],
            radius_m=radius_m,
            frame_index=frame_index,
            t_capture_ns=t_capture_ns,
            truncated=box_touches_edge(boxes_xyxy_px[k], image_wh)
            or centre_near_edge(c, image_wh, cut_margin_px),
            off_centre=off_centre(c, image_wh),
        )
        for k, c in zip(grounded, uv, strict=True)
    ]
    return grounded, sightings


def seen_span_y_m(footprint_cart_m: npt.NDArray[np.float64]) -> tuple[float, float] | None:
    """The lateral span (cart y, m) the camera sees at every x of its ground footprint
    (``CameraModel.footprint_cart_m``, [4, 2]): between the second-lowest and second-highest
    corner y (a yawed or tilted camera's footprint is not a rectangle); None without 4 finite
    corners."""
    y = np.sort(np.asarray(footprint_cart_m, np.float64).reshape(-1, 2)[:, 1])
    if len(y) < 4 or not np.all(np.isfinite(y)):
        return None
    return (float(y[1]), float(y[-2]))


def unseen_reach_m(
    footprint_cart_m: npt.NDArray[np.float64], reach_y_m: tuple[float, float]
) -> tuple[float, float]:
    """How much of the bar's reach across the cart (``targets.reach_y_m``) the camera never sees,
    on the low-y and the high-y side, m (0 where the view covers it; inf without a footprint),
    outside :func:`seen_span_y_m`."""
    span = seen_span_y_m(footprint_cart_m)
    if span is None:
        return (math.inf, math.inf)
    return (max(0.0, span[0] - reach_y_m[0]), max(0.0, reach_y_m[1] - span[1]))


def drop_reason(
    *,
    x_cart_m: float,
    y_cart_m: float,
    confidence: float,
    age_ms: float,
    model_healthy: bool,
    min_confidence: float,
    reach_y_m: tuple[float, float],
    min_x_m: float,
    latency_budget_ms: float,
) -> str:
    """Why a target must not be sent ("" when it may), first rule first: an unhealthy model, a
    low confidence, out of the sprayer's reach, a frame older than the latency budget."""
    if not model_healthy:
        return "model_unhealthy"
    if confidence < min_confidence:
        return "low_confidence"
    if not (reach_y_m[0] <= y_cart_m <= reach_y_m[1]) or x_cart_m < min_x_m:
        return "out_of_reach"
    if age_ms > latency_budget_ms:
        return f"stale_frame ({age_ms:.0f} ms > {latency_budget_ms:.0f} ms)"
    return ""


def drop_reason_for(
    rules: TargetsConfig,
    *,
    x_cart_m: float,
    y_cart_m: float,
    confidence: float,
    age_ms: float,
    model_healthy: bool,
) -> str:
    """:func:`drop_reason` under config ``[targets]`` (``rules``): what the daemon applies."""
    return drop_reason(
        x_cart_m=x_cart_m,
        y_cart_m=y_cart_m,
        confidence=confidence,
        age_ms=age_ms,
        model_healthy=model_healthy,
        min_confidence=rules.min_confidence,
        reach_y_m=rules.reach_y_m,
        min_x_m=rules.min_x_m,
        latency_budget_ms=rules.latency_budget_ms,
    )


@dataclass
class Track:
    target_id: int
    x_odom_m: float
    y_m: float
    confidence: float
    radius_m: float
    hits: int = 1
    first_frame: int = 0
    last_frame: int = 0
    sent_xy_odom_m: tuple[float, float] | None = None
    history: list[tuple[float, float]] = field(default_factory=list)
    truncated: list[bool] = field(default_factory=list)  # per history entry
    tiers: list[int] = field(default_factory=list)
    """Per history entry: 0 a central whole view, 1 another whole view, 2 a cut one."""
    confirmed: bool = False

    def cart_xy_m(self, odometer_m: float) -> tuple[float, float]:
        return (self.x_odom_m - odometer_m, self.y_m)

    def mark_sent(self) -> None:
        """The sprayer has this track where it is now: later moves are measured from here."""
        self.sent_xy_odom_m = (self.x_odom_m, self.y_m)


@dataclass(frozen=True)
class Update:
    """What a frame did to a track: ``is_new`` (first sighting) or ``moved`` (re-send)."""

    track: Track
    is_new: bool
    moved: bool
    sighting: int = -1
    """Index of the sighting (in ``Associator.update``'s list) this update came from."""
    send: bool = True
    """Whether this update should go to the sprayer: the track is confirmed and new to it, never
    sent yet, or moved."""


def send_by_x_m(
    *,
    view_near_x_m: float,
    spray_radius_m: float,
    speed_mps: float,
    latency_s: float,
    frame_interval_s: float,
) -> float:
    """The cart x (m) at or below which a plant seen now cannot be sent in time from a later view
    (edge/targets.py docstring): the further forward of the view's near edge and the spray radius
    plus the cart's travel over the loop's capture-to-target latency, plus its travel to the next
    frame. A stopped cart gives the near edge itself."""
    speed = max(speed_mps, 0.0)
    in_time_x_m = max(view_near_x_m, spray_radius_m + speed * max(latency_s, 0.0))
    return in_time_x_m + speed * max(frame_interval_s, 0.0)


def view_near_x_m(footprint_cart_m: npt.NDArray[np.float64]) -> float:
    """The near edge of the camera's view on the ground (cart x, m) at every y of it: the
    second-lowest corner x of the footprint (``CameraModel.footprint_cart_m``; a yawed camera's
    near edge slants); -inf without 4 finite corners (then no view is a last one)."""
    x = np.sort(np.asarray(footprint_cart_m, np.float64).reshape(-1, 2)[:, 0])
    if len(x) < 4 or not np.all(np.isfinite(x)):
        return -math.inf
    return float(x[1])


class Associator:
    def __init__(
        self,
        *,
        radius_m: float,
        update_move_m: float = 0.01,
        forget_behind_m: float = 0.3,
        truncated_radius_m: float | None = None,
        confirm_hits: int = 1,
        confirm_by_x_m: float = -math.inf,
        central_off_centre: float = 0.5,
        same_frame_merge_m: float = 0.0,
    ):
        """``confirm_hits`` = 1 sends every track at its first sighting (no confirmation);
        ``same_frame_merge_m`` = 0 lets every unmatched sighting start a track."""
        if radius_m <= 0:
            raise ValueError(f"radius_m must be > 0, got {radius_m}")
        self.radius_m = radius_m
        self.truncated_radius_m = 2.5 * radius_m if truncated_radius_m is None else truncated_radius_m
        if self.truncated_radius_m < radius_m:
            raise ValueError(f"truncated_radius_m must be >= radius_m, got {self.truncated_radius_m}")
        if confirm_hits < 1:
            raise ValueError(f"confirm_hits must be >= 1, got {confirm_hits}")
        if same_frame_merge_m < 0:
            raise ValueError(f"same_frame_merge_m must be >= 0, got {same_frame_merge_m}")
        self.same_frame_merge_m = same_frame_merge_m
        self.update_move_m = update_move_m
        self.forget_behind_m = forget_behind_m
        self.confirm_hits = confirm_hits
        self.confirm_by_x_m = confirm_by_x_m
        self.central_off_centre = central_off_centre
        self.tracks: list[Track] = []
        self._next_id = 1
        self._send_by_x_m = -math.inf
        self.pieces: dict[int, int] = {}
        """Of the last ``update``: each sighting that started no track as a piece of a stronger
        one (index in its list) -> the target id of the plant it belongs to (its colour in Rerun)."""

    @classmethod
    def from_config(cls, targets: TargetsConfig, **overrides: Any) -> Associator:
        """The association ``nutsedge run`` uses, from config ``[targets]``; ``overrides`` replace
        those of its settings that the config holds, by argument name (benchmarks replay a drive
        with other rules); the constructor's other arguments keep their defaults."""
        settings: dict[str, Any] = {
            "radius_m": targets.association_radius_m,
            "confirm_hits": targets.confirm_hits,
            "confirm_by_x_m": targets.confirm_by_x_m,
            "central_off_centre": targets.central_off_centre,
            "same_frame_merge_m": targets.same_frame_merge_m,
        }
        unknown = set(overrides) - set(settings)
        if unknown:
            raise TypeError(f"Associator.from_config: unknown setting(s) {sorted(unknown)}")
        return cls(**{**settings, **overrides})

    @property
    def plants_seen(self) -> int:
        """How many distinct plants (target ids) have been seen."""
        return self._next_id - 1

    def update(
        self, sightings: list[Sighting], odometer_at_capture_m: float, *, send_by_x_m: float = -math.inf
    ) -> list[Update]:
        """Match one frame's sightings to tracks; returns every track the frame touched.
        ``send_by_x_m``: a held track seen at or below this cart x is confirmed, as no later view
        could send it in time (module docstring, :func:`send_by_x_m`); -inf = never."""
        self._send_by_x_m = send_by_x_m
        self.tracks = [t for t in self.tracks if t.x_odom_m - odometer_at_capture_m > -self.forget_behind_m]
        pts = np.array([[s.x_cart_m + odometer_at_capture_m, s.y_cart_m] for s in sightings]).reshape(-1, 2)
        taken: set[int] = set()
        updates: list[Update] = []
        if self.tracks and len(pts):
            tr = np.array([[t.x_odom_m, t.y_m] for t in self.tracks])
            d = np.linalg.norm(pts[:, None, :] - tr[None, :, :], axis=-1)
            cut = (
                np.array([s.truncated for s in sightings])[:, None]
                | np.array([all(t.truncated) for t in self.tracks])[None, :]
            )
            gate = np.where(cut, self.truncated_radius_m, self.radius_m)
            for flat in np.argsort(d, axis=None):
                i, j = divmod(int(flat), len(self.tracks))
                if d[i, j] > self.truncated_radius_m:
                    break
                if d[i, j] > gate[i, j]:
                    continue
                if i in taken or any(u.track is self.tracks[j] for u in updates):
                    continue
                taken.add(i)
                merged = self._merge(self.tracks[j], pts[i], sightings[i])
                updates.append(dataclasses.replace(merged, sighting=i))
        fresh, absorbed_by = self._fresh(pts, sightings, taken)
        track_of: dict[int, Track] = {u.sighting: u.track for u in updates}
        for i, s in enumerate(sightings):
            if i not in fresh:
                continue
            t = Track(
                target_id=self._next_id,
                x_odom_m=float(pts[i, 0]),
                y_m=float(pts[i, 1]),
                confidence=s.confidence,
                radius_m=s.radius_m,
                first_frame=s.frame_index,
                last_frame=s.frame_index,
                history=[(float(pts[i, 0]), float(pts[i, 1]))],
                truncated=[s.truncated],
                tiers=[self._tier(s)],
            )
            self._next_id += 1
            self.tracks.append(t)
            send = self._confirm(t, s)
            updates.append(Update(track=t, is_new=True, moved=False, sighting=i, send=send))
            track_of[i] = t
        self.pieces = {i: track_of[k].target_id for i, k in absorbed_by.items()}
        return updates

    def _fresh(
        self, pts: npt.NDArray[np.float64], sightings: list[Sighting], taken: set[int]
    ) -> tuple[set[int], dict[int, int]]:
        """The unmatched sightings that start a track: each one unless a stronger sighting of the
        same frame (one that matched a track, or a more confident new one) lies within
        ``same_frame_merge_m`` of it, which makes it a piece of that plant detected apart; and
        each such piece -> the nearest stronger sighting."""
        unmatched = [i for i in range(len(sightings)) if i not in taken]
        if self.same_frame_merge_m <= 0:
            return set(unmatched), {}
        kept = sorted(taken)
        fresh: set[int] = set()
        absorbed_by: dict[int, int] = {}
        for i in sorted(unmatched, key=lambda k: -sightings[k].confidence):
            if kept:
                d = np.linalg.norm(pts[kept] - pts[i], axis=1)
                if float(d.min()) <= self.same_frame_merge_m:
                    absorbed_by[i] = kept[int(np.argmin(d))]
                    continue
            kept.append(i)
            fresh.add(i)
        return fresh, absorbed_by

    def _tier(self, s: Sighting) -> int:
        if s.truncated:
            return 2
        return 0 if s.off_centre < self.central_off_centre else 1

    def _confirm(self, t: Track, s: Sighting) -> bool:
        """Confirm ``t`` if it has earned it (module docstring); whether it is confirmed."""
        if not t.confirmed:
            t.confirmed = (
                t.hits >= self.confirm_hits
                or min(t.tiers) == 0
                or s.x_cart_m <= max(self.confirm_by_x_m, self._send_by_x_m)
            )
        return t.confirmed

    def _merge(self, t: Track, xy_odom: npt.NDArray[np.float64], s: Sighting) -> Update:
        t.history.append((float(xy_odom[0]), float(xy_odom[1])))
        t.truncated.append(s.truncated)
        t.tiers.append(self._tier(s))
        tiers = np.array(t.tiers)
        # A plant cut by the image edge has a biased centre, one far from the image centre a
        # less sure one: the best views win.
        h = np.array(t.history)[tiers == tiers.min()]
        t.x_odom_m, t.y_m = float(np.median(h[:, 0])), float(np.median(h[:, 1]))
        t.hits += 1
        t.last_frame = s.frame_index
        t.confidence = max(t.confidence, s.confidence)
        t.radius_m = max(t.radius_m, s.radius_m)
        # Never sent (its first try was dropped: a stale frame, low confidence, the link down):
        # try again with this sighting, or the plant would never be sprayed.
        moved = (
            t.sent_xy_odom_m is None or math.dist(t.sent_xy_odom_m, (t.x_odom_m, t.y_m)) > self.update_move_m
        )
        return Update(track=t, is_new=False, moved=moved, send=self._confirm(t, s) and moved)
