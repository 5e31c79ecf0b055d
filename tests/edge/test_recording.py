"""edge.recording: the --rerun spec, recordings read back (rrd verify + the SDK's RrdReader), rotation,
off mode, and a viewer that is absent never blocking the caller."""

from __future__ import annotations

import logging
import shutil
import socket
import subprocess
import sys
import textwrap
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from edge.memory import thread_count
from edge.recording import (
    MAP_TARGETS,
    PATH_CAMERA_3D,
    PATH_CENTRES,
    PATH_DETECTIONS,
    PATH_FIELD_TARGETS,
    PATH_FPS,
    PATH_IMAGE,
    PATH_LATENCY,
    PATH_LINK,
    PATH_LOG,
    PATH_MASKS,
    PATH_PEAKS,
    PATH_SKELETONS,
    PATH_TARGETS,
    Detections,
    LoopStatus,
    MapTargets,
    RecordedCamera,
    Recorder,
    RecorderLogHandler,
    RerunSpec,
    RerunSpecError,
    TargetMarks,
    mask_outlines_px,
    parse_rerun_spec,
    skeleton_strips_px,
)

REPO = Path(__file__).resolve().parents[2]


def _rerun_cli() -> str:
    near = Path(sys.executable).parent / "rerun"
    found = str(near) if near.is_file() else shutil.which("rerun")
    assert found, "the `rerun` CLI (installed with rerun-sdk) is missing next to the interpreter and on PATH"
    return found


def rrd_verify(*paths: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [_rerun_cli(), "rrd", "verify", *map(str, paths)], capture_output=True, text=True, timeout=60
    )


def read_rrd(path: Path) -> dict[str, list[Any]]:
    """Entity path -> record batches of the first recording store (via rerun.chunk.RrdReader)."""
    from rerun.chunk import RrdReader

    out: dict[str, list[Any]] = {}
    for chunk in RrdReader(path).stream().to_chunks():
        out.setdefault(chunk.entity_path.lstrip("/"), []).append(chunk.to_record_batch())
    return out


def column(batches: list[Any], name: str) -> list[Any]:
    values: list[Any] = []
    for b in batches:
        if name in b.schema.names:
            values.extend(b.column(name).to_pylist())
    return values


def camera() -> RecordedCamera:
    k = np.array([[920.0, 0, 599.5], [0, 920.0, 399.5], [0, 0, 1]])
    rot = np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]])
    return RecordedCamera(
        camera_matrix_px=k,
        image_size_wh=(1200, 800),
        rotation_cart_from_cam=rot,
        camera_position_cart_m=np.array([0.0, 0.0, -0.5]),
        footprint_cart_m=np.array([[0.2, -0.3], [0.2, 0.3], [-0.2, 0.3], [-0.2, -0.3]]),
    )


def frame_kwargs(i: int, rng: np.random.Generator, *, n_targets: int = 2) -> dict[str, Any]:
    prob = np.zeros((60, 80), np.float32)
    prob[20:40, 30:50] = 0.02  # a KL-style P_o: small values, its own peak decides the outline
    return {
        "frame_index": i,
        "capture_wall_ns": 1_700_000_000_000_000_000 + i * 200_000_000,
        "image_rgb": rng.integers(0, 255, (120, 160, 3), dtype=np.uint8),
        "detections": Detections(
            boxes_xyxy_px=np.array([[10.0, 10, 90, 70], [100, 50, 150, 110]]),
            scores=np.array([0.93, 0.61]),
            masks=[(prob, (10, 10)), (prob[:, :50], (100, 50))],
            skeletons_px=[np.array([[50.0, 40, 70, 20], [50, 40, 30, 60]]), np.zeros((0, 4))],
            centres_px=np.array([[50.0, 40], [125, 80]]),
            peaks_px=np.array([[51.0, 41], [124, 79], [300, 200]]),
        ),
        "targets": TargetMarks(
            targets_cart_m=rng.uniform(-0.2, 0.2, (n_targets, 2)),
            target_ids=np.arange(n_targets) + 100 * i,
            target_radius_m=0.03,
        ),
        "status": LoopStatus(
            latency_ms={"infer": 95.0 + i, "decode": 12.5},
            fps=5.0,
            drops={"stale": i},
            link_state="up" if i < 2 else "no heartbeat",
        ),
    }


# --- the spec ------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("off", RerunSpec(mode="off")),
        ("default", RerunSpec(mode="save")),
        (" default ", RerunSpec(mode="save")),
        ("save:runs/a.rrd", RerunSpec(mode="save", path=Path("runs/a.rrd"))),
        ("save:/tmp/x:y.rrd", RerunSpec(mode="save", path=Path("/tmp/x:y.rrd"))),
        ("serve", RerunSpec(mode="serve", host="127.0.0.1", port=9876)),
        ("serve:9000", RerunSpec(mode="serve", host="127.0.0.1", port=9000)),
        ("serve:0.0.0.0", RerunSpec(mode="serve", host="0.0.0.0", port=9876)),
        ("serve:0.0.0.0:9001", RerunSpec(mode="serve", host="0.0.0.0", port=9001)),
        ("serve:[::1]:9002", RerunSpec(mode="serve", host="::1", port=9002)),
        ("connect", RerunSpec(mode="connect", url="rerun+http://127.0.0.1:9876/proxy")),
        (
            "connect:rerun+http://192.168.1.5:9876/proxy",
            RerunSpec(mode="connect", url="rerun+http://192.168.1.5:9876/proxy"),
        ),
    ],
)
def test_parse_rerun_spec_forms(text: str, expected: RerunSpec) -> None:
    assert parse_rerun_spec(text) == expected


def test_default_spec_goes_into_the_run_dir() -> None:
    spec = parse_rerun_spec("default", run_dir="runs/run-1")
    assert spec == RerunSpec(mode="save", path=Path("runs/run-1/recording.rrd"))
    assert parse_rerun_spec("off", run_dir="runs/run-1").mode == "off"


@pytest.mark.parametrize(
    ("text", "why"),
    [
        ("save", "needs a path"),
        ("save:", "needs a path"),
        ("serve:", "host and/or port"),
        ("serve:0.0.0.0:99999", "port '99999'"),
        ("serve:host:abc", "port 'abc'"),
        ("connect:http://x:9876/proxy", "must start with"),
        ("connect:rerun+http:///proxy", "has no host"),
        ("file:a.rrd", "unknown form"),
        ("", "unknown form"),
    ],
)
def test_parse_rerun_spec_errors_name_the_allowed_forms(text: str, why: str) -> None:
    with pytest.raises(RerunSpecError) as err:
        parse_rerun_spec(text)
    message = str(err.value)
    assert why in message
    for form in ("save:PATH", "serve[:HOST][:PORT]", "connect[:URL]", "off", "default"):
        assert form in message


def test_constructor_rejects_bad_settings(tmp_path: Path) -> None:
    for kwargs in ({"jpeg_quality": 0}, {"image_scale": 0.0}, {"image_every_n": 0}, {"rotate_mb": 0.0}):
        with pytest.raises(ValueError, match=next(iter(kwargs))):
            Recorder(spec="off", run_dir=tmp_path, **kwargs)


# --- pure conversions ------------------------------------------------------------------------


def test_mask_outlines_follow_offsets_scale_and_own_peak() -> None:
    prob = np.zeros((20, 30), np.float32)
    prob[5:15, 10:20] = 0.004  # far below 0.5: cut at half of its own peak
    outlines, owner = mask_outlines_px([(prob, (100, 200))], 0.5)
    assert owner.tolist() == [0]
    ring = outlines[0]
    assert np.allclose(ring[0], ring[-1])  # closed
    # pixel columns 10..19 -> points 110.5..119.5 in the frame, times the scale 0.5
    assert ring[:, 0].min() == pytest.approx(110.5 * 0.5)
    assert ring[:, 0].max() == pytest.approx(119.5 * 0.5)
    assert ring[:, 1].min() == pytest.approx(205.5 * 0.5)


def test_mask_outlines_of_a_label_composite_and_empty_input() -> None:
    labels = np.zeros((40, 40), np.int32)
    labels[2:8, 2:8] = 1
    labels[20:30, 20:30] = 3
    outlines, owner = mask_outlines_px(labels, 1.0)
    assert sorted(owner.tolist()) == [0, 2]
    assert len(outlines) == 2
    assert mask_outlines_px([], 1.0)[0] == []
    assert mask_outlines_px(np.zeros((0, 0), np.float32), 1.0)[0] == []
    assert mask_outlines_px([(np.zeros((5, 5), np.float32), (0, 0))], 1.0)[0] == []  # no peak, no outline


def test_skeleton_strips_keep_the_plant_of_each_segment() -> None:
    strips, plant = skeleton_strips_px([np.array([[0.0, 0, 10, 10], [0, 0, -4, 2]]), np.zeros((0, 4))], 0.5)
    assert plant.tolist() == [0, 0]
    assert np.allclose(strips[0], [[0, 0], [5, 5]])
    assert skeleton_strips_px([], 1.0)[0] == []


# --- recordings read back --------------------------------------------------------------------


def test_saved_recording_verifies_and_reads_back(tmp_path: Path) -> None:
    path = tmp_path / "run.rrd"
    rng = np.random.default_rng(1)
    n_frames, n_targets = 4, 3
    with Recorder(
        spec=f"save:{path}", rotate_mb=None, camera=camera(), image_scale=0.5, queue_frames=16
    ) as recorder:
        for i in range(n_frames):
            assert recorder.log_frame(**frame_kwargs(i, rng, n_targets=n_targets))
        assert recorder.log_text("warning", "camera exposure clipped")
        assert recorder.flush(timeout_s=10.0)
    status = recorder.status()
    assert status.frames_logged == n_frames
    assert status.errors == 0 and status.frames_dropped == {}
    assert status.files == (path,)

    run = rrd_verify(path)
    assert run.returncode == 0, run.stdout + run.stderr

    data = read_rrd(path)
    for entity in (
        PATH_IMAGE,
        PATH_DETECTIONS,
        PATH_MASKS,
        PATH_SKELETONS,
        PATH_CENTRES,
        PATH_PEAKS,
        PATH_TARGETS,
        PATH_CAMERA_3D,
        f"{PATH_LATENCY}/infer",
        f"{PATH_LATENCY}/decode",
        PATH_FPS,
        "metrics/drops/stale",
        PATH_LINK,
        PATH_LOG,
        "world",
        "world/footprint",
    ):
        assert entity in data, f"{entity} missing; logged: {sorted(data)}"
    assert sorted(column(data[PATH_IMAGE], "frame")) == list(range(n_frames))
    assert sorted(column(data[PATH_TARGETS], "frame")) == list(range(n_frames))
    positions = column(data[PATH_TARGETS], "Points3D:positions")
    assert sum(len(p) for p in positions) == n_frames * n_targets
    assert all(abs(xyz[2]) < 1e-9 for p in positions for xyz in p)  # on the ground z = 0
    labels = column(data[PATH_DETECTIONS], "Boxes2D:labels")
    assert labels[0] == ["nutsedge 0.93", "nutsedge 0.61"]
    capture = column(data[PATH_IMAGE], "capture_time")
    assert len(capture) == n_frames
    assert column(data[PATH_IMAGE], "EncodedImage:media_type")[0] == ["image/jpeg"]
    # the link is logged when it changes only: up, then no heartbeat
    assert [t[0] for t in column(data[PATH_LINK], "TextLog:text")] == ["link up", "link no heartbeat"]
    assert ["WARNING"] in column(data[PATH_LOG], "TextLog:level")
    # the 3D camera: K and the pose, static
    # the pinhole is that of the logged image (image_scale 0.5), so 2D and 3D line up
    assert column(data[PATH_CAMERA_3D], "Pinhole:resolution")[0] == [[600.0, 400.0]]
    # the default blueprint travels with the file
    from rerun.chunk import RrdReader

    assert len(RrdReader(path).blueprints()) == 1


def test_map_targets_keep_the_newest_and_move_a_resent_one() -> None:
    held = MapTargets(capacity=3)
    for tid in range(1, 6):
        held.add(tid, (float(tid), 0.1, 0.0), 0.02)
    assert held.ids() == [3, 4, 5] and len(held) == 3
    held.add(3, (7.5, -0.2, 0.0), 0.04)  # sent again, moved: the newest now, where sent last
    assert held.ids() == [4, 5, 3]
    assert held.xyz_m().tolist()[-1] == [7.5, -0.2, 0.0] and held.radii_m().tolist() == [0.02, 0.02, 0.04]
    assert MapTargets().xyz_m().shape == (0, 3)
    with pytest.raises(ValueError, match="capacity"):
        MapTargets(capacity=0)


def test_the_map_is_one_bounded_entity_over_a_shift_of_targets(tmp_path: Path) -> None:
    """An entity per target sent grew the Rerun SDK by kilobytes for every target of a shift."""
    path = tmp_path / "map.rrd"
    rng = np.random.default_rng(3)
    n_frames, per_frame = 30, 12  # 360 distinct targets, more than the map holds
    with Recorder(spec=f"save:{path}", rotate_mb=None, camera=camera(), queue_frames=64) as recorder:
        for i in range(n_frames):
            assert recorder.log_frame(**frame_kwargs(i, rng, n_targets=per_frame), cart_odom_m=0.1 * i)
        assert recorder.flush(timeout_s=10.0)
    data = read_rrd(path)
    assert not [e for e in data if e.startswith(f"{PATH_FIELD_TARGETS}/")], sorted(data)
    labels = column(data[PATH_FIELD_TARGETS], "Points3D:labels")
    assert len(labels) == n_frames and max(len(b) for b in labels) == MAP_TARGETS
    newest = sorted(100 * i + k for i in range(n_frames) for k in range(per_frame))[-MAP_TARGETS:]
    assert sorted(int(lab[1:]) for lab in labels[-1]) == newest


def test_raw_images_and_every_nth_image(tmp_path: Path) -> None:
    path = tmp_path / "raw.rrd"
    rng = np.random.default_rng(2)
    with Recorder(
        spec=f"save:{path}", rotate_mb=None, jpeg_quality=None, image_every_n=2, queue_frames=16
    ) as r:
        for i in range(5):
            r.log_frame(**frame_kwargs(i, rng))
    data = read_rrd(path)
    assert sorted(column(data[PATH_IMAGE], "frame")) == [0, 2, 4]
    assert "Image:buffer" in data[PATH_IMAGE][0].schema.names
    assert sorted(column(data[PATH_TARGETS], "frame")) == [0, 1, 2, 3, 4]


def test_rotation_makes_several_files_each_verifiable(tmp_path: Path) -> None:
    rng = np.random.default_rng(3)
    n_frames = 12
    with Recorder(
        spec="default",
        run_dir=tmp_path / "runs",
        recording_name="cart",
        rotate_mb=0.05,
        jpeg_quality=None,  # raw 80×60 images ≈ 14 kB a frame, so 50 kB rotates every few frames
        camera=camera(),
        queue_frames=32,
    ) as recorder:
        for i in range(n_frames):
            recorder.log_frame(**frame_kwargs(i, rng))
            recorder.flush(timeout_s=10.0)  # the file grows as the SDK's batcher writes it
            time.sleep(0.25)
    files = sorted((tmp_path / "runs").glob("cart-*.rrd"))
    assert [f.name for f in files][:2] == ["cart-000.rrd", "cart-001.rrd"]
    assert len(files) >= 2
    assert tuple(files) == recorder.status().files
    run = rrd_verify(*files)
    assert run.returncode == 0, run.stdout + run.stderr
    from rerun.chunk import RrdReader

    frames: list[int] = []
    for f in files:
        data = read_rrd(f)
        assert PATH_CAMERA_3D in data, f"{f.name} lacks the camera"
        frames += column(data.get(PATH_TARGETS, []), "frame")
        # every file opens with the whole default layout (one blueprint stream for all files)
        reader = RrdReader(f)
        (blueprint,) = reader.blueprints()
        assert len(list(reader.stream(store=blueprint))) >= 10, f"{f.name}: blueprint incomplete"
    assert sorted(frames) == list(range(n_frames))


def test_rotation_leaves_no_threads_behind(tmp_path: Path) -> None:
    """The SDK never frees a stream Python dropped (its batcher and sink threads, their memory);
    with a new stream and blueprint stream per file, a daemon rotating every 90 s grew by ~3 MB
    and 2 threads a file. Twenty rotations and more here must leave no threads behind."""
    rng = np.random.default_rng(4)
    with Recorder(
        spec="default",
        run_dir=tmp_path / "runs",
        rotate_mb=0.02,
        max_files=3,
        jpeg_quality=None,  # raw 80×60 images ≈ 14 kB a frame: a new file every frame or two
        camera=camera(),
        queue_frames=64,
    ) as recorder:

        def log(frames: range) -> tuple[int, int]:
            for i in frames:
                recorder.log_frame(**frame_kwargs(i, rng))
                recorder.flush(timeout_s=10.0)
            return thread_count(), int(recorder.status().files[-1].stem.rsplit("-", 1)[1])

        # The SDK's own threads (its runtime, the one stream and its blueprint) start with the
        # first files; after that the count must not move.
        threads_early, file_early = log(range(6))
        threads_late, file_late = log(range(6, 50))
    assert file_late - file_early >= 20, (file_early, file_late)
    assert threads_late <= threads_early + 1, (threads_early, threads_late, file_late - file_early)


def test_max_files_deletes_the_oldest(tmp_path: Path) -> None:
    rng = np.random.default_rng(4)
    with Recorder(
        spec=f"save:{tmp_path / 'x.rrd'}", rotate_mb=0.03, max_files=2, jpeg_quality=None, queue_frames=32
    ) as recorder:
        for i in range(10):
            recorder.log_frame(**frame_kwargs(i, rng))
            recorder.flush(timeout_s=10.0)
            time.sleep(0.25)
    left = sorted(tmp_path.glob("x-*.rrd"))
    assert len(left) == 2
    assert left[-1].name > "x-001.rrd"


# --- never in the way ------------------------------------------------------------------------


def test_off_does_nothing_and_costs_nothing(tmp_path: Path) -> None:
    rng = np.random.default_rng(5)
    kwargs = frame_kwargs(0, rng)
    recorder = Recorder(spec="off", run_dir=tmp_path / "runs")
    n = 2000
    t0 = time.perf_counter()
    for i in range(n):
        assert recorder.log_frame(**{**kwargs, "frame_index": i}) is False
    per_call_s = (time.perf_counter() - t0) / n
    assert recorder.log_text("info", "x") is False
    assert recorder.flush() and recorder.close()
    assert not (tmp_path / "runs").exists()
    assert per_call_s < 50e-6, f"off costs {per_call_s * 1e6:.1f} µs a frame"
    assert recorder.status().healthy


def test_full_queue_drops_frames_and_counts_them(tmp_path: Path) -> None:
    rng = np.random.default_rng(6)
    kw = frame_kwargs(0, rng)
    big = rng.integers(0, 255, (800, 1200, 3), dtype=np.uint8)
    with Recorder(spec=f"save:{tmp_path / 'q.rrd'}", rotate_mb=None, queue_frames=1) as recorder:
        accepted = [recorder.log_frame(**{**kw, "frame_index": i, "image_rgb": big}) for i in range(30)]
    status = recorder.status()
    assert not all(accepted)
    assert status.frames_dropped.get("queue_full", 0) == accepted.count(False)
    assert status.frames_logged == accepted.count(True)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_connect_to_a_dead_port_never_blocks_nor_raises(tmp_path: Path) -> None:
    """In a subprocess, like the daemon: every call returns at once, close is bounded, exit is prompt."""
    port = _free_port()
    script = textwrap.dedent(
        f"""
        import time, numpy as np
        from edge.recording import LoopStatus, Recorder, TargetMarks
        r = Recorder(spec="connect:rerun+http://127.0.0.1:{port}/proxy", probe_interval_s=0.2)
        img = np.zeros((800, 1200, 3), np.uint8)
        worst = 0.0
        for i in range(40):
            t = time.perf_counter()
            r.log_frame(frame_index=i, capture_wall_ns=time.time_ns(), image_rgb=img,
                        status=LoopStatus(fps=5.0),
                        targets=TargetMarks(targets_cart_m=np.zeros((2, 2)), target_ids=[1, 2]))
            r.log_text("info", "hello")
            worst = max(worst, time.perf_counter() - t)
            time.sleep(0.02)
        t = time.perf_counter()
        flushed = r.flush(timeout_s=0.5)
        closed = r.close(timeout_s=1.0)
        s = r.status()
        print("WORST", worst, "CLOSE", time.perf_counter() - t, "FLUSHED", flushed,
              "HEALTHY", s.healthy, "DROPPED", s.frames_dropped.get("viewer_unreachable", 0), "LOGGED", s.frames_logged)
        """
    )
    t0 = time.perf_counter()
    run = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=60, cwd=REPO)
    wall_s = time.perf_counter() - t0
    assert run.returncode == 0, run.stderr[-2000:]
    words = run.stdout.split()
    got = dict(zip(words[::2], words[1::2], strict=True))
    # Non-blocking: a call that waited on the unreachable viewer would take its connect time-out
    # (seconds); 0.5 s leaves room for a loaded machine's scheduling.
    assert float(got["WORST"]) < 0.5, run.stdout
    assert float(got["CLOSE"]) < 2.0, run.stdout
    assert got["HEALTHY"] == "False"
    assert int(got["DROPPED"]) > 0 and int(got["LOGGED"]) == 0
    assert wall_s < 20.0, f"the process took {wall_s:.1f} s to exit"


def test_serve_binds_localhost_and_logs(tmp_path: Path) -> None:
    port = _free_port()
    with Recorder(spec=f"serve:{port}") as recorder:
        rng = np.random.default_rng(7)
        recorder.log_frame(**frame_kwargs(0, rng))
        assert recorder.flush(timeout_s=5.0)
        with socket.create_connection(("127.0.0.1", port), timeout=2.0):
            pass
        assert recorder.status().healthy, recorder.status()
    assert recorder.status().frames_logged == 1


def test_log_handler_forwards_records(tmp_path: Path) -> None:
    path = tmp_path / "log.rrd"
    logger = logging.getLogger("nutsedge.test.recording")
    logger.propagate = False
    with Recorder(spec=f"save:{path}", rotate_mb=None) as recorder:
        handler = RecorderLogHandler(recorder)
        logger.addHandler(handler)
        try:
            logger.warning("no heartbeat for %d s", 3)
        finally:
            logger.removeHandler(handler)
    texts = column(read_rrd(path)[PATH_LOG], "TextLog:text")
    assert ["nutsedge.test.recording: no heartbeat for 3 s"] in texts


def test_connect_to_a_live_server_logs_frames() -> None:
    """A gRPC server sink (serve) accepts SDK clients, so it stands in for a viewer."""
    port = _free_port()
    rng = np.random.default_rng(8)
    with Recorder(spec=f"serve:{port}") as server:
        assert server.flush(timeout_s=10.0)  # the server is up (the worker opened the sink first)
        with Recorder(spec=f"connect:rerun+http://127.0.0.1:{port}/proxy", queue_frames=16) as client:
            for i in range(3):
                assert client.log_frame(**frame_kwargs(i, rng))
            assert client.flush(timeout_s=10.0)
            status = client.status()
            assert status.healthy, status
        assert server.status().healthy
    assert status.frames_logged == 3 and status.frames_dropped == {}


def test_log_camera_takes_a_calib_camera_model(tmp_path: Path) -> None:
    import warnings

    from calib.model import default_camera

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the nominal camera warns that it is uncalibrated
        model = default_camera()
    path = tmp_path / "cam.rrd"
    with Recorder(spec=f"save:{path}", rotate_mb=None) as recorder:
        assert recorder.log_camera(model)
    assert recorder.paths == (path,)
    data = read_rrd(path)
    w, h = model.image_size_wh
    scale = recorder.image_scale  # the pinhole is the logged image's: frame size x image_scale
    assert column(data[PATH_CAMERA_3D], "Pinhole:resolution")[0] == [[round(w * scale), round(h * scale)]]
    k = np.array(column(data[PATH_CAMERA_3D], "Pinhole:image_from_camera")[0][0]).reshape(3, 3).T
    assert k[0, 0] == pytest.approx(model.camera_matrix[0, 0] * scale, rel=1e-5)
    translation = column(data[PATH_CAMERA_3D], "Transform3D:translation")[0][0]
    assert translation == pytest.approx(list(model.camera_position_cart_m))
    ring = column(data["world/footprint"], "LineStrips3D:strips")[0][0]
    assert len(ring) >= 4 and all(p[2] == pytest.approx(model.ground_z_cart_m) for p in ring)
