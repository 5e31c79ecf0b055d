"""The daemon end to end on loopback: simulated camera over the demo field, a real ONNX model in
onnxruntime (a tiny randomly initialised export that always emits detections: these tests check
the plumbing and the fail-closed rules, not detection quality), the simulated autopilot as the
MAVLink peer, a real journal and a real Rerun recording."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
from _mavproxy import start_mavproxy_router
from helpers.daemon import autopilot, started_autopilot
from helpers.daemon import daemon_overrides as overrides

from edge.config import ConfigError, load_config
from edge.daemon import Daemon
from edge.journal import read_journal
from edge.parts import StartupError

REPO = Path(__file__).resolve().parents[2]


def run_daemon(model: Path, run_dir: Path, *extra: str) -> tuple[Daemon, dict]:  # type: ignore[type-arg]
    cfg = load_config(None, overrides(model, run_dir, *extra))
    d = Daemon(config=cfg, run_dir=run_dir)
    received: list[dict] = []  # type: ignore[type-arg]
    try:
        d.start()
        while d.step():
            pass
    finally:
        if started_autopilot(d) is not None:  # the last frame's packets may still be on the loopback socket
            received = autopilot(d).wait_for("NUTSEDGE_SPRAY_TARGET", count=d.stats.sent, timeout_s=2.0)
        summary = d.close()
    summary["received"] = received
    return d, summary


def rrd_verify(path: Path) -> None:
    rerun = Path(sys.executable).parent / "rerun"
    proc = subprocess.run(
        [str(rerun), "rrd", "verify", str(path)], capture_output=True, text=True, timeout=120
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr


def test_bounded_run_sends_targets_the_autopilot_receives(edge_model: Path, tmp_path: Path) -> None:
    d, s = run_daemon(edge_model, tmp_path, "run.max_frames=6")
    assert s["frames"] == 6 and s["stop_reason"] == "max_frames"
    journal = read_journal(tmp_path / "targets.jsonl")
    assert not journal.torn and not journal.unresolved
    sent = [e for e in journal.entries if e["event"] == "sent"]
    assert len(sent) == s["targets_sent"] > 0
    got = s["received"]
    # Every target the journal says was sent reached the pymavlink peer, decoded field by field.
    assert sorted(m["target_id"] for m in got) == sorted(e["target_id"] for e in sent)
    # Same order per target id (a NEW, then UPDATEs when the estimate moved).
    for tid in {e["target_id"] for e in sent}:
        mine = [e for e in sent if e["target_id"] == tid]
        theirs = [m for m in got if m["target_id"] == tid]
        for e, m in zip(mine, theirs, strict=True):
            assert m["x_m"] == pytest.approx(e["x_cart_m"], abs=1e-4)
            assert m["y_m"] == pytest.approx(e["y_cart_m"], abs=1e-4)
            assert m["time_capture_usec"] == e["capture_time_usec"] and m["signed"] is False
        assert [m["flags"] for m in theirs] == [1] + [2] * (len(theirs) - 1)
    # Plausible ground coordinates: inside the nominal camera's footprint (0.08-0.52 m ahead).
    footprint = d.parts.camera.footprint_cart_m()
    for e in sent:
        assert footprint[:, 0].min() - 0.05 <= e["x_cart_m"] <= footprint[:, 0].max() + 0.05
        assert abs(e["y_cart_m"]) <= abs(footprint[:, 1]).max() + 0.05
    assert s["recording"]
    for path in s["recording"]:
        rrd_verify(Path(path))


def _sent_by_source(
    model: Path, root: Path, sources: tuple[str, ...], frames: int, *extra: str
) -> dict[str, list]:  # type: ignore[type-arg]
    """The sorted (x, y) cart points the daemon sent over the same ``frames`` frames, per
    ``model.centre_source``."""
    sent = {}
    for source in sources:
        run_dir = root / source
        _, s = run_daemon(
            model, run_dir, f"run.max_frames={frames}", f'model.centre_source="{source}"', *extra
        )
        assert s["frames"] == frames and s["targets_sent"] > 0, (s["targets_dropped"], s["detections"])
        entries = [e for e in read_journal(run_dir / "targets.jsonl").entries if e["event"] == "sent"]
        sent[source] = sorted((e["x_cart_m"], e["y_cart_m"]) for e in entries)
    return sent


def test_centre_source_picks_the_centre_head_the_decoder_or_their_mean(
    edge_model_centres: Path, tmp_path: Path
) -> None:
    """A model with a centre head sprays at the head's centres with ``model.centre_source =
    "model"``, at the decoder's with "decoder", and at neither with "mean" (halfway between), on
    the same frames."""
    sent = _sent_by_source(edge_model_centres, tmp_path, ("model", "decoder", "mean"), frames=4)
    assert sent["model"] != sent["decoder"]
    assert sent["mean"] != sent["model"] and sent["mean"] != sent["decoder"]


def test_the_peak_source_sprays_at_the_centre_maps_peaks(tmp_path: Path) -> None:
    """The shipped model (it has a centre map) with ``model.centre_source = "peak"`` sends other
    points than with "mean" on the same frames, and still sends."""
    from edge.inference import SHIPPED_MODEL

    # Started with the demo field's first plants (1.33 m, 1.47 m) in view, every sighting sent
    # at once: a few frames of a slow model still see and send them.
    extra = ("sim.start_x_m=1.1", "targets.confirm_hits=1")
    sent = _sent_by_source(SHIPPED_MODEL, tmp_path, ("peak", "mean"), 6, *extra)
    assert sent["peak"] != sent["mean"]


@pytest.mark.parametrize("blend", ["mean", "model"])
def test_a_peak_blended_with_the_head_leaves_the_decoder_to_the_recorder(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, blend: str
) -> None:
    """``model.peak_blend = "model"`` keeps the skeleton decoder off the loop: each frame sends
    without decoding, and the recorder's thread decodes the skeletons it draws; with "mean" the
    loop decodes every frame before it sends."""
    import threading

    from edge.inference import SHIPPED_MODEL
    from edge.send import TargetSender

    events: list[tuple[str, bool]] = []  # (what, on the loop's thread)

    def mark(what: str) -> None:
        events.append((what, threading.current_thread() is threading.main_thread()))

    decode, send = Daemon._decode, TargetSender.send
    monkeypatch.setattr(Daemon, "_decode", staticmethod(lambda r: (mark("decode"), decode(r))[1]))
    monkeypatch.setattr(TargetSender, "send", lambda self, *a, **k: (mark("send"), send(self, *a, **k))[1])
    extra = ("sim.start_x_m=1.1", "targets.confirm_hits=1", f'model.peak_blend="{blend}"')
    _, s = run_daemon(SHIPPED_MODEL, tmp_path, "run.max_frames=3", 'model.centre_source="peak"', *extra)
    assert s["frames"] == 3 and s["targets_sent"] > 0
    loop = [what for what, main in events if main]
    elsewhere = [what for what, main in events if not main]
    if blend == "mean":
        assert loop == ["decode", "send"] * 3 and elsewhere == [], events
    else:
        assert loop == ["send"] * 3, events
        assert elsewhere == ["decode"] * 3, events  # every frame recorded (none dropped here)


def test_stale_frames_send_nothing(edge_model: Path, tmp_path: Path) -> None:
    _, s = run_daemon(edge_model, tmp_path, "run.max_frames=3", "targets.latency_budget_ms=0.001")
    assert s["targets_sent"] == 0 and s["received"] == []
    assert s["targets_dropped"].get("stale_frame", 0) > 0


def test_losing_the_heartbeat_stops_targets(edge_model: Path, tmp_path: Path) -> None:
    # The simulated autopilot beats at 1 Hz: the time-out must be longer than its period.
    cfg = load_config(None, overrides(edge_model, tmp_path, "link.heartbeat_timeout_s=1.5"))
    d = Daemon(config=cfg, run_dir=tmp_path)
    try:
        d.start()
        for _ in range(20):  # the first frames may pass before the link has its time fix
            if not d.step() or d.stats.sent > 0:
                break
        assert d.stats.sent > 0
        autopilot(d).send_heartbeat = False
        time.sleep(2.5)
        before = len(autopilot(d).received("NUTSEDGE_SPRAY_TARGET"))
        for _ in range(3):
            d.step()
        after = len(autopilot(d).received("NUTSEDGE_SPRAY_TARGET"))
    finally:
        summary = d.close()
    assert after == before, "targets left after the autopilot's heartbeat was lost"
    reasons = [
        e.get("reason") for e in read_journal(tmp_path / "targets.jsonl").entries if e["event"] == "dropped"
    ]
    assert any(r and r.startswith("link:") and "heartbeat" in r for r in reasons), reasons
    assert summary["targets_dropped"].get("link", 0) > 0


def test_startup_failures_spray_nothing(edge_model: Path, tmp_path: Path) -> None:
    with pytest.raises(StartupError, match=r"model: .*no such model file"):
        cfg = load_config(None, overrides(tmp_path / "missing.onnx", tmp_path))
        Daemon(config=cfg, run_dir=tmp_path / "a").run()
    bad = tmp_path / "bad.onnx"
    bad.write_bytes(b"not an onnx file at all")
    with pytest.raises(StartupError, match="not a loadable ONNX model"):
        Daemon(config=load_config(None, overrides(bad, tmp_path)), run_dir=tmp_path / "b").run()
    with pytest.raises(StartupError, match=r"camera: .*no such file, folder or device"):
        cfg = load_config(None, overrides(edge_model, tmp_path, f'camera.source="{tmp_path / "nocam.mp4"}"'))
        Daemon(config=cfg, run_dir=tmp_path / "c").run()
    with pytest.raises(ConfigError, match=r"camera\.fps"):
        load_config(None, overrides(edge_model, tmp_path, "camera.fps=0"))
    for name in ("a", "b", "c"):
        journal = read_journal(tmp_path / name / "targets.jsonl")
        assert journal.entries == []


def test_sigterm_mid_run_leaves_a_complete_journal_and_recording(edge_model: Path, tmp_path: Path) -> None:
    args = [sys.executable, "-m", "edge.cli_run", "--run-dir", str(tmp_path / "run")]
    for o in overrides(edge_model, tmp_path, "sim.realtime=true", "camera.fps=5"):
        args += ["--set", o]
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen(
        args, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env
    )
    journal_path = tmp_path / "run" / "targets.jsonl"
    deadline = time.monotonic() + 90
    while time.monotonic() < deadline:
        if journal_path.exists() and '"sent"' in journal_path.read_text():
            break
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.2)
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, err[-3000:]
    assert "stopped: SIGTERM" in out
    journal = read_journal(journal_path)
    assert not journal.torn and not journal.unresolved
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["targets_sent"] == len([e for e in journal.entries if e["event"] == "sent"]) > 0
    assert summary["recording"]
    for path in summary["recording"]:
        rrd_verify(Path(path))


def test_targets_cross_mavproxy_to_the_autopilot(
    edge_model: Path, tmp_path: Path, mavlink_mavproxy: Path
) -> None:
    import socket

    from edge.mavlink.sim_autopilot import SimAutopilot

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        router_port = int(sock.getsockname()[1])
    with SimAutopilot(heartbeat_rate_hz=5, ground_speed_mps=1.0) as sim:
        router = start_mavproxy_router(
            mavlink_mavproxy, master_port=sim.port, out_port=router_port, cwd=tmp_path
        )
        try:
            _, s = run_daemon(
                edge_model, tmp_path, "run.max_frames=4", f'link.url="udpout:127.0.0.1:{router_port}"'
            )
            got = sim.wait_for("NUTSEDGE_SPRAY_TARGET", count=max(s["targets_sent"], 1), timeout_s=5)
        finally:
            router.terminate()
            router.communicate(timeout=10)
    sent = [e for e in read_journal(tmp_path / "targets.jsonl").entries if e["event"] == "sent"]
    assert len(sent) == s["targets_sent"] > 0
    assert sorted(m["target_id"] for m in got) == sorted(e["target_id"] for e in sent)


def test_relay_mode_drives_the_nozzles_with_commands(edge_model: Path, tmp_path: Path) -> None:
    cfg = load_config(None, overrides(edge_model, tmp_path, "run.max_frames=4", 'link.mode="relay"'))
    d = Daemon(config=cfg, run_dir=tmp_path)
    try:
        d.start()
        while d.step():
            pass
        time.sleep(1.5)  # pulses are scheduled ahead of the bar; let them fire
        commands = autopilot(d).received("COMMAND_LONG")
        targets = autopilot(d).received("NUTSEDGE_SPRAY_TARGET")
    finally:
        summary = d.close()
    assert targets == []  # relay mode sends no target messages
    assert summary["targets_sent"] > 0
    assert commands and {c["command"] for c in commands} <= {181, 182}  # DO_SET_RELAY / DO_REPEAT_RELAY
    assert all(0 <= int(c["param1"]) < cfg.link.relay_nozzles for c in commands)


@pytest.mark.parametrize("margin_m", [0.04, 0.0])
def test_the_cut_margin_reaches_the_sightings_in_frame_pixels(
    edge_model: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, margin_m: float
) -> None:
    """targets.cut_margin_m is ground metres; the loop hands it to the sightings in frame pixels
    at the camera's own sampling (73.5 px for 4 cm on the nominal camera), and 0 keeps it off."""
    import edge.daemon as daemon_module

    seen: list[float] = []
    real = daemon_module.grounded_sightings

    def spy(**kw: Any) -> Any:
        seen.append(kw["cut_margin_px"])
        return real(**kw)

    monkeypatch.setattr(daemon_module, "grounded_sightings", spy)
    d, s = run_daemon(edge_model, tmp_path, "run.max_frames=2", f"targets.cut_margin_m={margin_m}")
    assert s["frames"] == 2 and len(seen) == 2
    assert d.parts.camera is not None
    expected_px = margin_m / d.parts.camera.m_per_px_at_centre()
    assert seen == [pytest.approx(expected_px)] * 2
    assert (expected_px > 70) == (margin_m > 0)


def test_the_sprayers_latency_counts_in_the_in_time_rule(
    edge_model: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """targets.sprayer_latency_ms is added to the loop's own latency where the loop decides that
    no later view could be sprayed in time (edge.targets.send_by_x_m)."""
    import edge.daemon as daemon_module

    real = daemon_module.send_by_x_m
    for ms, run in ((1000.0, "slow"), (0.0, "none")):
        seen: list[float] = []

        def spy(*, seen: list[float] = seen, **kw: Any) -> float:
            seen.append(kw["latency_s"])
            return real(**kw)

        monkeypatch.setattr(daemon_module, "send_by_x_m", spy)
        _, s = run_daemon(edge_model, tmp_path / run, "run.max_frames=3", f"targets.sprayer_latency_ms={ms}")
        assert s["frames"] == 3 and len(seen) == 3
        assert all((v >= 1.0) == (ms > 0) for v in seen), seen
