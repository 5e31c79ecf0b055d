"""Where the plant-centre error grows between the frame and the target (issue 16, item 3).

    .venv/bin/python benchmarks/bench_centres.py [--detectors model,oracle] [--speeds 1,2]
        [--fps 16] [--field edge/assets/demo_field/field.json] [--model edge/models/nutsedge_edge.onnx]
        [--start-x-m 0.3] [--length-m 0] [--same-frame-merge-m 0,0.03] [--min-confidence 0.5,0.8]

The edge chain without its clocks: the simulated camera (edge.capture.SimCamera, unpaced; the
daemon's camera model, ``edge.parts.build_camera``: nominal, ``camera.default_x_m`` = 0.3 m ahead
of the nozzle bar) renders frame k with the cart at x_k = start + v·k / fps, the detector infers, the skeleton
decoder gives each plant's centre, calib puts it on the ground, and the same
``edge.targets.Associator`` as the daemon fuses the sightings into tracks. Lockstep, so a slow
or busy machine gives the same figures as a fast one. ``--fps`` is the rate the daemon
*processes* at (16.5 frames/s measured with Rerun on), not the camera's 30.

A plant counts as reachable when the spray bar can reach it in the drive: not between the bar
and the camera's footprint (or past the bar) when the cart starts (``--start-x-m``; the strip's
first ~38 cm), reached by the bar before the last frame (the camera stops a footprint short of
the strip's end) and within
``targets.reach_y_m`` across it. ``plants_tracked`` / ``plants`` count every plant,
``reachable_tracked`` / ``plants_reachable`` those only (the hit rate no detector can beat is 1
there; the oracle's misses among all plants were plants behind the start). A plant is *tracked*
when it is the nearest plant of a sent target within the gate (2 spray radii), and *hit*
(``plants_hit``, ``reachable_hit``) when a sent target lies within one spray radius of its
centre, whichever plant the target was for: what the nozzle covers.

For every sighting (one plant in one frame), against the nearest true plant within 2 spray
radii: the ground error, whether its box touches the image edge (``truncated``), its distance
from the image centre. For every track: the error of the estimate the daemon would send (the
median of whole views, else of all views), of its first sighting (what the first target
carries), and of other fusion rules, and whether it is a duplicate (a second track on a plant
that already has one) or false (no plant within 2 radii; one past the strip's side, where there
is no ground truth and the simulated camera shows a reflection, is an ``off_strip_tracks``
instead: edge/sim/score.py).
Sightings are cut as the daemon's are (box on the border, or centre within
``targets.cut_margin_m`` of it). Detectors: ``model`` (the ONNX file
through onnxruntime, 2 threads), ``oracle`` (the field's true skeletons rendered as P_S through
the same decoder: the chain's own error), ``green`` (the green-threshold baseline), and, for a
model with a centre head (train/model/centre_head.py), ``model-head`` and ``model-decoder``: the
same model with the head's or the decoder's centre alone (``model`` uses the daemon's default
``model.centre_source``, "mean": halfway between the two), so the centres compare over the same
drive.
Each detector drives once per speed; every ``--same-frame-merge-m`` and ``--min-confidence``
value then replays the association and the send rules over that recorded drive (one row each,
no second inference).
Writes benchmarks/results/centres.json.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _report import report

REPO = Path(__file__).resolve().parents[1]


@dataclass
class View:
    track: int
    plant: int  # -1: no true plant within the gate
    err_m: float
    truncated: bool
    off_centre: float
    """Distance of the decoded centre from the image centre, as a fraction of the half-diagonal."""
    xy_m: tuple[float, float]


@dataclass
class Trk:
    views: list[View] = field(default_factory=list)
    sent_xy_m: tuple[float, float] | None = None


def _pct(values: list[float], q: float) -> float | None:
    return round(float(np.percentile(values, q)) * 100, 2) if values else None


@dataclass
class Recorded:
    """One detector's drive over the field: every frame's sightings with the cart's odometer at
    capture, so association rules replay without inference."""

    frames: list[tuple[list[Any], float]]
    truth: np.ndarray
    gate_m: float
    reachable: np.ndarray
    """Per true plant: the spray bar can reach it in this drive (seen by the camera before the
    bar reaches it: not behind the footprint at the first frame; reached by the last one; within
    the bar's reach across the strip)."""
    width_m: float = np.inf
    """The strip's width: past its sides there is no ground truth (edge.sim.score.off_strip)."""


def record(detector: str, speed_mps: float, a: argparse.Namespace) -> Recorded:
    import warnings

    from edge.config import Config
    from edge.field import load_field
    from edge.inference import InferenceEngine
    from edge.parts import build_camera
    from edge.sim.camera import SimCamera
    from edge.sim.green import GreenThresholdDetector
    from edge.sim.oracle import OracleDetector
    from edge.skeleton import decode_instance
    from edge.targets import Sighting, box_touches_edge, centre_near_edge, off_centre, spray_point_px

    cfg = Config()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        # The daemon's camera (edge.parts.build_camera): the nominal one, camera.default_x_m
        # ahead of the nozzle bar. (Until 2026-12-20 this was a camera over the bar, which saw
        # a plant only ~13 cm before the bar and so missed plants at 2 m/s that the daemon sees
        # three times as long.)
        camera = build_camera(cfg)
    fld = load_field(a.field)
    truth = np.array([p.center_m for p in fld.plants], np.float64).reshape(-1, 2)
    cam = SimCamera(
        field_map=fld, camera=camera, fps=a.fps, speed_mps=speed_mps, start_x_m=a.start_x_m, realtime=False
    )
    x_now = {"x": a.start_x_m}
    sources = {"model": cfg.model.centre_source, "model-head": "model", "model-decoder": "decoder"}
    if detector in sources:
        det: Any = InferenceEngine(model_path=Path(a.model), threads=2)
    elif detector == "oracle":

        class KnownX(OracleDetector):
            def locate(self, frame_rgb: np.ndarray) -> float:  # the lockstep knows where the cart is
                return x_now["x"]

        det = KnownX(field_map=fld, camera=camera, motion=None)  # type: ignore[arg-type]
    elif detector == "green":
        det = GreenThresholdDetector()
    else:
        raise SystemExit(f"unknown detector {detector!r}")
    gate_m = 2 * cfg.targets.spray_radius_m
    end_x = a.start_x_m + a.length_m if a.length_m > 0 else fld.length_m
    recorded = Recorded(
        frames=[],
        truth=truth,
        gate_m=gate_m,
        reachable=np.zeros(len(truth), bool),
        width_m=fld.width_m,
    )
    cut_margin_px = cfg.targets.cut_margin_m / camera.m_per_px_at_centre()
    while True:
        x_k = cam.cart_x_at(cam._index)
        if x_k > end_x:
            break
        frame = cam.read()
        if frame is None:
            break
        x_now["x"] = cam.cart_x_m_of_frame(frame.index)
        res = det.infer(frame.image_rgb)
        h, w = frame.image_rgb.shape[:2]
        sightings = []
        for inst in res.instances:
            plant = decode_instance(inst.prob_box, offset_uv_px=inst.offset_uv_px, score=inst.score)
            c = spray_point_px(inst.centre_px, plant.centre_px, sources.get(detector, "decoder"))
            if c is None:
                b = inst.box_xyxy_px
                c = ((b[0] + b[2]) / 2, (b[1] + b[3]) / 2)
            g = camera.pixel_to_ground(np.array([c], np.float64))[0]
            if not np.all(np.isfinite(g)):
                continue
            sightings.append(
                Sighting(
                    x_cart_m=float(g[0]),
                    y_cart_m=float(g[1]),
                    confidence=inst.score,
                    radius_m=cfg.targets.spray_radius_m,
                    frame_index=frame.index,
                    t_capture_ns=frame.t_mono_ns,
                    truncated=box_touches_edge(inst.box_xyxy_px, (w, h))
                    or centre_near_edge(c, (w, h), cut_margin_px),
                    off_centre=off_centre(c, (w, h)),
                )
            )
        recorded.frames.append((sightings, x_now["x"]))
    # A plant at x_p is past the bar once the cart's x exceeds x_p - min_x_m, the bar reaches it
    # when the cart is at x_p, and the camera's footprint starts view_near_x_m ahead of the bar:
    # those behind the footprint at the first frame (the strip's first ~38 cm with the nominal
    # camera, 8 cm ahead of the bar), those the bar has not reached by the last frame (the camera
    # stops a footprint short of the strip's end) and those outside the bar's reach or the
    # camera's view across the strip cannot be sprayed.
    x_first_m = recorded.frames[0][1] if recorded.frames else a.start_x_m
    x_last_m = recorded.frames[-1][1] if recorded.frames else a.start_x_m
    recorded.reachable = reachable_plants(
        truth,
        x_first_m=x_first_m,
        x_last_m=x_last_m,
        min_x_m=cfg.targets.min_x_m,
        reach_y_m=cfg.targets.reach_y_m,
        view_near_x_m=view_near_x_m(camera),
        view_y_m=view_y_range_m(camera),
    )
    return recorded


def view_near_x_m(camera: Any) -> float:
    """The nearest cart x (m) the camera sees on the ground: the footprint's edge towards the bar."""
    from edge.sim.score import footprint_extent_m

    return footprint_extent_m(camera.footprint_cart_m())[0][0]


def view_y_range_m(camera: Any) -> tuple[float, float]:
    """The cart y (m) the camera sees across the strip, as ``edge.sim.score.seen_region`` takes it."""
    from edge.sim.score import footprint_extent_m

    return footprint_extent_m(camera.footprint_cart_m())[1]


def reachable_plants(
    truth_xy_m: np.ndarray,
    *,
    x_first_m: float,
    x_last_m: float,
    min_x_m: float,
    reach_y_m: tuple[float, float],
    view_near_x_m: float = -np.inf,
    view_y_m: tuple[float, float] = (-np.inf, np.inf),
) -> np.ndarray:
    """Per plant (field x, y in m): whether the bar can spray it in a drive whose cart x runs from
    ``x_first_m`` to ``x_last_m`` (targets are sent while the plant's cart-frame x >= ``min_x_m``)
    and the camera, whose footprint starts ``view_near_x_m`` ahead of the bar and spans
    ``view_y_m`` across it, can see it first (a plant between the bar and the footprint at the
    start is never seen, nor one the bar reaches past the view's side: a field wider than the
    view, such as `nutsedge synth field`'s 0.7 m default under the nominal camera's 0.653 m)."""
    x, y = truth_xy_m[:, 0], truth_xy_m[:, 1]
    return np.asarray(
        (x - max(min_x_m, view_near_x_m) >= x_first_m)
        & (x <= x_last_m)
        & (y >= max(reach_y_m[0], view_y_m[0]))
        & (y <= min(reach_y_m[1], view_y_m[1]))
    )


def associate(
    detector: str,
    speed_mps: float,
    rec: Recorded,
    same_frame_merge_m: float,
    a: argparse.Namespace,
    min_confidence: float | None = None,
) -> dict[str, Any]:
    """The daemon's association (edge.targets.Associator) over a recorded drive, and its send
    rules (edge.targets.drop_reason_for: confidence, reach, the bar; a healthy model and no frame
    age in lockstep); one table row. ``min_confidence`` defaults to ``targets.min_confidence``."""
    from edge.config import Config
    from edge.targets import Associator, drop_reason_for

    cfg = Config()
    rules = (
        cfg.targets
        if min_confidence is None
        else dataclasses.replace(cfg.targets, min_confidence=min_confidence)
    )
    overrides = {
        "confirm_hits": a.confirm_hits,
        "confirm_by_x_m": a.confirm_by_x_m,
        "central_off_centre": a.central,
        "same_frame_merge_m": same_frame_merge_m,
    }
    assoc = Associator.from_config(cfg.targets, **{k: v for k, v in overrides.items() if v is not None})
    truth, gate_m = rec.truth, rec.gate_m
    tracks: dict[int, Trk] = {}
    for sightings, x_m in rec.frames:
        for u in assoc.update(sightings, x_m):
            s = sightings[u.sighting]
            xy = (s.x_cart_m + x_m, s.y_cart_m)
            d = np.hypot(truth[:, 0] - xy[0], truth[:, 1] - xy[1]) if len(truth) else np.zeros(0)
            k = int(np.argmin(d)) if len(d) else -1
            plant_id = k if k >= 0 and d[k] <= gate_m else -1
            t = tracks.setdefault(u.track.target_id, Trk())
            t.views.append(
                View(
                    u.track.target_id,
                    plant_id,
                    float(d[k]) if k >= 0 else np.inf,
                    s.truncated,
                    s.off_centre,
                    xy,
                )
            )
            x_c, y_c = u.track.cart_xy_m(x_m)
            dropped = drop_reason_for(
                rules,
                x_cart_m=x_c,
                y_cart_m=y_c,
                confidence=u.track.confidence,
                age_ms=0.0,
                model_healthy=True,
            )
            if u.send and not dropped:
                t.sent_xy_m = (u.track.x_odom_m, u.track.y_m)
                u.track.sent_xy_odom_m = t.sent_xy_m
    row = summarise(
        detector, speed_mps, len(rec.frames), tracks, truth, gate_m, a, rec.reachable, rec.width_m
    )
    return {**row, "same_frame_merge_m": same_frame_merge_m, "min_confidence": rules.min_confidence}


def _err(xy: tuple[float, float] | np.ndarray, truth: np.ndarray) -> tuple[int, float]:
    d = np.hypot(truth[:, 0] - xy[0], truth[:, 1] - xy[1])
    k = int(np.argmin(d))
    return k, float(d[k])


def summarise(
    detector: str,
    speed: float,
    frames: int,
    tracks: dict[int, Trk],
    truth: np.ndarray,
    gate_m: float,
    a: argparse.Namespace,
    reachable: np.ndarray,
    width_m: float = np.inf,
) -> dict[str, Any]:
    from edge.sim.score import off_strip

    views = [v for t in tracks.values() for v in t.views if v.plant >= 0]
    whole = [v.err_m for v in views if not v.truncated]
    cut = [v.err_m for v in views if v.truncated]
    central = [v.err_m for v in views if not v.truncated and v.off_centre < 0.5]
    rules: dict[str, list[float]] = {
        "sent": [],
        "first": [],
        "median_whole": [],
        "most_central": [],
        "mean_whole": [],
    }
    owner: dict[int, int] = {}
    duplicates = false_tracks = off_strip_tracks = held = 0
    for tid, t in sorted(tracks.items()):
        xy = np.array([v.xy_m for v in t.views])
        cut_flags = np.array([v.truncated for v in t.views])
        if t.sent_xy_m is None:
            held += 1  # never confirmed: nothing went to the sprayer
            continue
        if off_strip(t.sent_xy_m[1], width_m):
            off_strip_tracks += 1  # past the strip's side: no ground truth, a reflection on screen
            continue
        k, e = _err(t.sent_xy_m, truth)
        if e > gate_m:
            false_tracks += 1
            continue
        if k in owner:
            duplicates += 1
        owner.setdefault(k, tid)
        rules["sent"].append(e)
        rules["first"].append(_err(xy[0], truth)[1])
        use = xy[~cut_flags] if (~cut_flags).any() else xy
        rules["median_whole"].append(_err(np.median(use, axis=0), truth)[1])
        rules["mean_whole"].append(_err(use.mean(axis=0), truth)[1])
        offs = np.array([v.off_centre + (1.0 if v.truncated else 0.0) for v in t.views])
        rules["most_central"].append(_err(xy[int(np.argmin(offs))], truth)[1])
    plants_with_track = len(owner)
    # Hit: a sent target within one spray radius (gate / 2) of the plant's centre, whichever track
    # sent it (two plants 2 cm apart are both sprayed by one target).
    sent_xy = np.array([t.sent_xy_m for t in tracks.values() if t.sent_xy_m is not None], np.float64).reshape(
        -1, 2
    )
    if len(sent_xy) and len(truth):
        near_m = np.hypot(
            truth[:, None, 0] - sent_xy[None, :, 0], truth[:, None, 1] - sent_xy[None, :, 1]
        ).min(1)
        hit = near_m <= gate_m / 2
    else:
        hit = np.zeros(len(truth), bool)
    row: dict[str, Any] = {
        "detector": detector,
        "speed_mps": speed,
        "fps": a.fps,
        "frames": frames,
        "views": len(views),
        "view_cm_p50": _pct([v.err_m for v in views], 50),
        "view_cm_p95": _pct([v.err_m for v in views], 95),
        "whole_view_cm_p95": _pct(whole, 95),
        "cut_view_cm_p95": _pct(cut, 95),
        "cut_share": round(len(cut) / max(len(views), 1), 3),
        "central_view_cm_p95": _pct(central, 95),
        "tracks": len(tracks),
        "held_tracks": held,
        "plants_tracked": plants_with_track,
        "plants": len(truth),
        "reachable_tracked": sum(1 for k in owner if reachable[k]),
        "plants_reachable": int(reachable.sum()),
        "plants_hit": int(hit.sum()),
        "reachable_hit": int((hit & reachable).sum()),
        "duplicate_tracks": duplicates,
        "false_tracks": false_tracks,
        "off_strip_tracks": off_strip_tracks,
        "targets_per_plant": round(
            (len(tracks) - held - false_tracks - off_strip_tracks) / max(plants_with_track, 1), 3
        ),
    }
    for name, errs in rules.items():
        row[f"track_{name}_cm_p50"] = _pct(errs, 50)
        row[f"track_{name}_cm_p95"] = _pct(errs, 95)
    return row


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--detectors", default="model,oracle")
    p.add_argument("--speeds", default="1,2")
    p.add_argument("--fps", type=float, default=16.0)
    p.add_argument("--field", default=str(REPO / "edge" / "assets" / "demo_field" / "field.json"))
    p.add_argument("--model", default=str(REPO / "edge" / "models" / "nutsedge_edge.onnx"))
    p.add_argument("--start-x-m", type=float, default=0.3)
    p.add_argument("--length-m", type=float, default=0.0, help="0 = to the strip's end")
    p.add_argument("--name", default="centres")
    p.add_argument(
        "--confirm-hits", type=int, default=None, help="default: the daemon's targets.confirm_hits"
    )
    p.add_argument("--confirm-by-x-m", type=float, default=None, help="default: targets.confirm_by_x_m")
    p.add_argument("--central", type=float, default=None, help="default: targets.central_off_centre")
    p.add_argument(
        "--same-frame-merge-m",
        default="",
        help="comma list of targets.same_frame_merge_m values (0 = off), each a row over the same "
        "recorded drive (default: the config's)",
    )
    p.add_argument(
        "--min-confidence",
        default="",
        help="comma list of targets.min_confidence values (a track is sent once one of its "
        "sightings scored this much), each a row over the same recorded drive (default: the config's)",
    )
    a = p.parse_args()
    load = os.getloadavg()
    from edge.config import Config

    merges = (
        [float(m) for m in a.same_frame_merge_m.split(",")]
        if a.same_frame_merge_m
        else [Config().targets.same_frame_merge_m]
    )
    confidences = (
        [float(c) for c in a.min_confidence.split(",")]
        if a.min_confidence
        else [Config().targets.min_confidence]
    )
    rows = []
    for d in a.detectors.split(","):
        for sp in a.speeds.split(","):
            rec = record(d.strip(), float(sp), a)
            rows += [associate(d.strip(), float(sp), rec, m, a, c) for m in merges for c in confidences]
    report(a.name, rows, {"load_average": load, "field": a.field, "model": a.model})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
