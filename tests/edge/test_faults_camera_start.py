"""Camera errors and the start-up promise (issue 13): a source with no decodable frame in its
first seconds is a start-up failure (exit 3, nothing sprayed); truncated JPEGs are dropped; a
single image file is a one-frame source; reopening a camera always backs off."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
from _fault_rig import journal, make_daemon, scripted_camera, step_for
from helpers.daemon import autopilot

from edge.capture import decode_image_file
from edge.field import DEFAULT_FIELD, load_field
from edge.parts import StartupError, build_camera
from edge.sim.camera import SimCamera

DEVICE = 'camera.source="/dev/video-scripted"'


def demo_frames_bgr(d_cfg: object, count: int) -> list[np.ndarray]:
    from edge.config import Config

    assert isinstance(d_cfg, Config)
    sim = SimCamera(
        field_map=load_field(DEFAULT_FIELD),
        camera=build_camera(d_cfg),
        fps=5.0,
        speed_mps=1.0,
        realtime=False,
    )
    frames = []
    for _ in range(count):
        f = sim.read()
        assert f is not None
        frames.append(cv2.cvtColor(f.image_rgb, cv2.COLOR_RGB2BGR))
    return frames


def write_jpeg(path: Path, bgr: np.ndarray) -> bytes:
    ok, buf = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, 90])
    assert ok
    path.write_bytes(buf.tobytes())
    return buf.tobytes()


def test_a_folder_of_undecodable_jpegs_is_a_startup_failure(edge_model: Path, tmp_path: Path) -> None:
    """Before: the link started, 0 frames were processed and the daemon exited 0."""
    folder = tmp_path / "images"
    folder.mkdir()
    for k in range(3):
        (folder / f"{k:03d}.jpg").write_bytes(b"\xff\xd8 this is not a jpeg " * 20)
    run_dir = tmp_path / "run"
    d = make_daemon(edge_model, run_dir, f'camera.source="{folder}"', "camera.first_frame_timeout_s=3")
    with pytest.raises(StartupError, match=r"^camera: .*gave no decodable 480x320 frame .*corrupt 3"):
        d.run()
    assert autopilot(d).received("NUTSEDGE_SPRAY_TARGET") == []
    assert journal(run_dir).entries == []


def test_a_camera_with_no_good_frame_at_start_is_a_startup_failure(
    edge_model: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A device that opens but only ever gives corrupt frames: exit 3 after the time-out."""
    d = make_daemon(edge_model, tmp_path, DEVICE, "camera.first_frame_timeout_s=1.5")
    with (
        scripted_camera(monkeypatch, d, [(100_000, "corrupt_grey")]),
        pytest.raises(StartupError, match=r"no decodable 480x320 frame within 1.5 s .*corrupt"),
    ):
        d.run()
    assert journal(tmp_path).entries == []


def test_a_truncated_jpeg_is_dropped_and_sends_nothing(edge_model: Path, tmp_path: Path) -> None:
    """Before: libjpeg decoded the first half and grey below, and such a frame sent a target."""
    folder = tmp_path / "images"
    folder.mkdir()
    run_dir = tmp_path / "run"
    d = make_daemon(edge_model, run_dir, f'camera.source="{folder}"')
    good0, cut, good2 = demo_frames_bgr(d.cfg, 3)
    write_jpeg(folder / "000.jpg", good0)
    whole = write_jpeg(folder / "001.jpg", cut)
    (folder / "001.jpg").write_bytes(whole[: len(whole) // 2])
    write_jpeg(folder / "002.jpg", good2)
    rgb, why = decode_image_file(folder / "001.jpg")
    assert rgb is None and why == "truncated JPEG (no end-of-image marker)"
    summary = d.run()
    assert d.parts.grabber is not None and d.parts.grabber.stats.dropped["corrupt"] == 1
    # Unpaced, the grabber may replace the first good frame by the last before the loop takes it.
    assert summary["frames"] + d.parts.grabber.stats.replaced == 2
    assert summary["stop_reason"] == "end of source"
    assert summary["targets_sent"] > 0, "the control: the good frames send targets"
    assert not [e for e in journal(run_dir).entries if e["frame_index"] == 1], "the truncated frame sent"


def test_a_single_image_file_is_a_one_frame_source(edge_model: Path, tmp_path: Path) -> None:
    """Before: the file reopened 20-76 times a second, a log line each, forever."""
    run_dir = tmp_path / "run"
    d = make_daemon(edge_model, run_dir, f'camera.source="{tmp_path / "one.jpg"}"')
    write_jpeg(tmp_path / "one.jpg", demo_frames_bgr(d.cfg, 1)[0])
    summary = d.run()
    assert summary["frames"] == 1 and summary["stop_reason"] == "end of source"
    assert d.parts.grabber is not None and d.parts.grabber.stats.reconnects == 0


def test_a_file_that_is_not_an_image_or_video_is_refused(edge_model: Path, tmp_path: Path) -> None:
    notes = tmp_path / "notes.jpg"
    notes.write_text("not an image")
    d = make_daemon(
        edge_model, tmp_path / "run", f'camera.source="{notes}"', "camera.first_frame_timeout_s=2"
    )
    with pytest.raises(StartupError, match=r"not a JPEG"):
        d.run()


def test_reopening_a_camera_that_yields_nothing_backs_off(
    edge_model: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A camera that opens at once and then gives nothing: reopened after 0.5, 1, 2 s (doubling),
    not in a tight loop (before: ~20 reopens a second at the rig's 20 fps)."""
    d = make_daemon(edge_model, tmp_path, DEVICE, "camera.retry_initial_s=0.5", "camera.retry_max_s=8.0")
    try:
        with scripted_camera(monkeypatch, d, [(1, "good"), (100_000, "none")]) as cam:
            d.start()
            step_for(d, 3.0)
            opens = cam.opens
    finally:
        d.close()
    assert 2 <= opens <= 4, f"{opens} opens in ~3 s"
