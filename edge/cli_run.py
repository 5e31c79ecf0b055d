"""``nutsedge run``, ``nutsedge config`` and ``nutsedge doctor``: the cart operator's commands.

nutsedge run [--config FILE] [--set section.key=value ...] [--link URL] [--baud N] [--rerun SPEC]
             [--source SRC] [--max-frames N] [--run-dir DIR [--continue]]

Exit status: 0 stopped as asked (SIGTERM, end of source, max frames); 2 a file to fix (config,
calibration, signing key, run folder); 3 the model is missing or broken; 4 the camera or the link
could not be opened (nothing sprayed in 2-4); 5 the target journal could not be written:
spraying stopped at once.
nutsedge config --default          print the commented default configuration
nutsedge config --check FILE       validate a file and print what it resolves to
nutsedge doctor [--config FILE]    check camera, model, calibration, link and disk

``nutsedge run`` exits 0 after a clean stop (SIGTERM, end of the source, --max-frames), 2 for a
file to fix (config, camera calibration, signing key), 3 for a missing or broken model, 4 when the
camera or the link cannot be opened (may come back: deploy/nutsedge.service restarts only on this).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import shutil
import sys
from pathlib import Path
from typing import Any

from edge.config import DEFAULT_TOML, Config, ConfigError, load_config

LOG = logging.getLogger("nutsedge")


def _add_config_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", help="TOML file (default: built-in defaults)")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE", help="override one key")


def _load(a: argparse.Namespace, extra: list[str]) -> Config:
    return load_config(a.config, [*a.set, *extra])


def run_main(argv: list[str]) -> int:
    from edge.memory import fix_mmap_threshold

    fix_mmap_threshold()  # before the first frame: see edge/memory.py (-52 MB peak measured)
    p = argparse.ArgumentParser(
        prog="nutsedge run", description="The on-cart daemon (see `nutsedge config --default`)."
    )
    _add_config_args(p)
    p.add_argument(
        "--link", help="pymavlink connection string of the autopilot (default: simulated on loopback)"
    )
    p.add_argument(
        "--baud", type=int, help="serial line speed for a serial --link (link.baud, default 57600)"
    )
    p.add_argument("--rerun", help="save:PATH | serve[:ADDR] | connect:URL | off | default")
    p.add_argument("--source", help="camera source (sim:FIELD, /dev/video0, file, folder, ...)")
    p.add_argument("--max-frames", type=int, help="stop after N frames")
    p.add_argument("--run-dir", help="where the journal, recording and summary go (default runs/run-TIME)")
    p.add_argument(
        "--continue",
        dest="continue_run",
        action="store_true",
        help="--run-dir holds an earlier run: append to its journal, record into new files",
    )
    a = p.parse_args(argv)
    extra = []
    if a.link:
        extra.append(f"link.url={json.dumps(a.link)}")
    if a.baud is not None:
        extra.append(f"link.baud={a.baud}")
    if a.rerun:
        extra.append(f"rerun.spec={json.dumps(a.rerun)}")
    if a.source:
        extra.append(f"camera.source={json.dumps(a.source)}")
    if a.max_frames is not None:
        extra.append(f"run.max_frames={a.max_frames}")
    try:
        cfg = _load(a, extra)
    except ConfigError as exc:
        print(f"nutsedge run: config: {exc}", file=sys.stderr)
        return 2
    from edge.daemon import Daemon
    from edge.logs import setup_logging
    from edge.parts import StartupError
    from edge.run_dir import RunDirError, new_run_dir, prepare_run_dir

    run_dir = Path(a.run_dir) if a.run_dir else new_run_dir(cfg.run.runs_dir)
    try:
        prepare_run_dir(run_dir, continue_run=a.continue_run)
    except RunDirError as exc:
        print(f"nutsedge run: {exc}", file=sys.stderr)
        return 2
    setup_logging("INFO", json_lines=cfg.run.log_json)
    daemon = Daemon(config=cfg, run_dir=run_dir)
    daemon.install_signal_handlers()
    try:
        summary = daemon.run()
    except StartupError as exc:
        print(f"nutsedge run: not started, nothing sprayed: {exc}", file=sys.stderr)
        return exc.exit_code
    print(_summary_text(summary))
    if daemon.exit_code:
        print(f"nutsedge run: stopped spraying: {summary.get('stop_reason', '')}", file=sys.stderr)
    return daemon.exit_code


def _summary_text(s: dict[str, Any]) -> str:
    dropped = ", ".join(f"{k} {v}" for k, v in sorted(s.get("targets_dropped", {}).items())) or "none"
    rec = ", ".join(s.get("recording", [])) or "off"
    lines = [
        f"nutsedge run: {s['frames']} frames in {s['seconds']} s ({s['fps']} fps), {s['detections']} detections, "
        f"{s['plants']} plants",
        f"  targets sent {s['targets_sent']}, dropped: {dropped}",
        f"  capture-to-target latency p50 {s['latency_ms_p50']} ms, p95 {s['latency_ms_p95']} ms",
        f"  stopped: {s.get('stop_reason', '')}",
    ]
    sc = s.get("spray_score")
    if sc:
        lines.append(
            f"  simulated sprayer vs the field's truth: {sc['hit']}/{sc['plants']} plants hit, "
            f"{sc['false_sprays']} false sprays, {sc['herbicide_pct']} % of the strip sprayed "
            f"({s['run_dir']}/score.png)"
        )
    lines += [
        f"  journal: {s.get('journal', '')}",
        f"  recording: {rec}",
        f"  summary: {s['run_dir']}/summary.json",
    ]
    return "\n".join(lines)


def config_main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(prog="nutsedge config")
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument("--default", action="store_true", help="print the commented default configuration")
    g.add_argument("--check", metavar="FILE", help="validate FILE and print the resolved configuration")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE")
    a = p.parse_args(argv)
    if a.default:
        print(DEFAULT_TOML, end="")
        return 0
    try:
        cfg = load_config(a.check, a.set)
    except ConfigError as exc:
        print(f"nutsedge config: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(dataclasses.asdict(cfg), indent=1))
    return 0


OK, WARN, FAIL = "ok", "WARN", "FAIL"


def doctor_main(argv: list[str]) -> int:
    """Check each part the daemon needs and say what is wrong.

    Each line is ``ok``, ``WARN`` (the daemon runs, but not as well as it could: an uncalibrated
    camera) or ``FAIL`` (the daemon would not start, or would not spray); exit 0 unless one FAILs.
    """
    p = argparse.ArgumentParser(prog="nutsedge doctor")
    _add_config_args(p)
    p.add_argument("--link-timeout-s", type=float, default=3.0)
    a = p.parse_args(argv)
    results: list[tuple[str, str, str]] = []
    try:
        cfg = _load(a, [])
        results.append(("config", OK, a.config or "built-in defaults"))
    except ConfigError as exc:
        print(f"FAIL config: {exc}")
        return 2
    import cv2

    from edge.capture import CameraError
    from edge.inference import InferenceEngine, ModelError
    from edge.parts import build_camera, build_rig, model_path, open_frame_source
    from edge.targets import describe_centre_source

    try:
        cam = build_camera(cfg)
        if cam.is_calibrated:
            results.append(("calibration", OK, cam.describe().splitlines()[0]))
        else:
            results.append(
                (
                    "calibration",
                    WARN,
                    "UNCALIBRATED nominal camera (targets may be off by cm): run `nutsedge calib`",
                )
            )
    except (ValueError, OSError, cv2.error) as exc:  # CalibrationError is a ValueError
        results.append(("calibration", FAIL, str(exc)))
        cam = None
    if cam is not None:
        results.append(_doctor_reach(cfg, cam))
    try:
        model = model_path(cfg)
        eng = InferenceEngine(model_path=model, threads=cfg.model.threads)
        centres = describe_centre_source(
            cfg.model.centre_source,
            has_head="centres" in eng.output_names,
            has_map=eng.centre_map is not None,
            peak_weight=cfg.model.peak_weight,
            blend=cfg.model.peak_blend,
        )
        results.append(
            (
                "model",
                OK,
                f"{model} v{eng.contract.version}, input {eng.contract.input_hw}, centres from {centres}",
            )
        )
        results.append(("model outputs", *_model_self_test(eng, cfg)))
    except ModelError as exc:
        results.append(("model", FAIL, str(exc)))
    if cam is not None:
        try:
            rig = build_rig(cfg, realtime=False)
            src = open_frame_source(cfg, cam, realtime=False, rig=rig)
            frame = src.read()
            src.close()
            ok = (
                frame is not None
                and (frame.image_rgb.shape[1], frame.image_rgb.shape[0]) == cam.image_size_wh
            )
            results.append(
                (
                    "camera",
                    OK if ok else FAIL,
                    f"{cfg.camera.source}: " + ("frame ok" if ok else "no frame of the configured size"),
                )
            )
        except CameraError as exc:
            results.append(("camera", FAIL, str(exc)))
    results.append(_doctor_link(cfg, a.link_timeout_s))
    runs = Path(cfg.run.runs_dir)
    runs.mkdir(parents=True, exist_ok=True)
    free_gb = shutil.disk_usage(runs).free / 1e9
    results.append(("disk", OK if free_gb > 1.0 else FAIL, f"{free_gb:.1f} GB free under {runs}"))
    for name, status, msg in results:
        print(f"{status:<4} {name}: {msg}")
    return 1 if any(status == FAIL for _, status, _ in results) else 0


def _doctor_reach(cfg: Config, cam: Any) -> tuple[str, str, str]:
    """Whether the camera sees the whole of the bar's reach: a plant in a band it never sees is
    never sprayed. A WARN where a band is wider than the spray radius (the spray aimed at a plant
    just inside the view still covers a band narrower than that)."""
    from edge.targets import seen_span_y_m, unseen_reach_m

    foot = cam.footprint_cart_m()
    lo, hi = unseen_reach_m(foot, cfg.targets.reach_y_m)
    r0, r1 = cfg.targets.reach_y_m
    span = seen_span_y_m(foot)
    seen = "no part of the ground" if span is None else f"y {span[0]:+.3f}..{span[1]:+.3f} m across the cart"
    msg = f"the camera sees {seen}, the bar reaches {r0:+.3f}..{r1:+.3f} m (targets.reach_y_m)"
    if max(lo, hi) <= cfg.targets.spray_radius_m:
        return (
            "reach",
            OK,
            msg
            + (
                f"; {100 * max(lo, hi):.1f} cm unseen at most, within the spray radius"
                if max(lo, hi) > 0
                else ""
            ),
        )
    return (
        "reach",
        WARN,
        msg + f": {100 * lo:.1f} cm on the low side and {100 * hi:.1f} cm on the high side are never "
        "seen, so plants there are never sprayed; mount the camera higher or narrow targets.reach_y_m",
    )


def _doctor_link(cfg: Config, timeout_s: float) -> tuple[str, str, str]:
    """Open the configured link and wait up to ``timeout_s`` for the autopilot to be healthy."""
    if cfg.link.url == "sim":
        return ("link", OK, "simulated autopilot (loopback)")
    from edge.mavlink.errors import LinkError
    from edge.mavlink.link import MavLink
    from edge.parts import signing_key_path, wait_until_healthy

    where = cfg.link.url + (f" at {cfg.link.baud} baud" if cfg.link.url.startswith("/dev/") else "")
    try:
        link = MavLink(
            url=cfg.link.url,
            baud=cfg.link.baud,
            signing_key_path=signing_key_path(cfg),
        ).start()
        wait_until_healthy(link, timeout_s)
        h = link.health()
        link.close()
        return ("link", OK if h.healthy else FAIL, where + ("" if h.healthy else ": " + "; ".join(h.reasons)))
    except (LinkError, OSError, ValueError) as exc:  # reported, never raised: doctor reports all parts
        return ("link", FAIL, f"{where}: {exc}")


def _model_self_test(engine: Any, cfg: Config) -> tuple[str, str]:
    """One inference on the shipped test frame (the demo field under the configured camera
    size, where it has plants) through the engine's own output checks."""
    from calib.model import default_camera
    from edge.field import DEFAULT_FIELD, load_field
    from edge.inference import ModelOutputError
    from edge.sim.camera import SimCamera

    size = (cfg.camera.width_px, cfg.camera.height_px)
    sim = SimCamera(
        field_map=load_field(DEFAULT_FIELD),
        camera=default_camera(size, camera_xy_cart_m=(0.3, 0.0), warn=False),  # a test frame, not the cart
        fps=10.0,
        speed_mps=1.0,
        start_x_m=TEST_FRAME_X_M,
        exposure_noise=0.0,
        realtime=False,
    )
    frame = sim.read()
    if frame is None:
        return FAIL, f"the shipped test frame could not be rendered from {DEFAULT_FIELD}"
    try:
        result = engine.infer(frame.image_rgb)
    except ModelOutputError as exc:
        return FAIL, f"{exc} on the shipped test frame: this model must not spray"
    except RuntimeError as exc:  # onnxruntime's own errors (Fail, InvalidArgument) subclass it
        return FAIL, f"inference failed on the shipped test frame: {exc}"
    return OK, f"{len(result.instances)} detections on the shipped test frame, all outputs valid"


TEST_FRAME_X_M = 1.0
"""Where on the demo field the doctor's test frame is taken (metres along the strip)."""


def main(argv: list[str]) -> int:
    return run_main(argv)


if __name__ == "__main__":
    raise SystemExit(run_main(sys.argv[1:]))
