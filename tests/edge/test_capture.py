import itertools
import json
import time
import warnings
from pathlib import Path

import cv2
import numpy as np
import pytest
from helpers.wait import wait_until

from calib.model import default_camera
from edge.capture import (
    CameraError,
    Frame,
    FrameGrabber,
    Grabbed,
    ImageFolderSource,
    open_source,
)
from edge.config import load_config
from edge.field import FieldError, load_field
from edge.sim.camera import SimCamera
from edge.sim.rig import open_sim_camera


def _field(tmp_path: Path, dot_xy_m: tuple[float, float], length_m: float = 3.0) -> Path:
    ppm = 1000.0
    img = np.full((int(length_m * ppm), 600, 3), 90, np.uint8)
    col = (dot_xy_m[1] + 0.3) * ppm - 0.5
    row = dot_xy_m[0] * ppm - 0.5
    cv2.circle(img, (int(round(col)), int(round(row))), 6, (0, 0, 255), -1)  # BGR red
    cv2.imwrite(str(tmp_path / "f.png"), img)
    doc = {
        "format": "nutsedge-field",
        "version": 1,
        "image": "f.png",
        "px_per_m": ppm,
        "length_m": length_m,
        "width_m": 0.6,
        "plants": [{"id": 0, "center_m": list(dot_xy_m), "radius_m": 0.01}],
    }
    (tmp_path / "field.json").write_text(json.dumps(doc))
    return tmp_path / "field.json"


@pytest.fixture
def camera():  # type: ignore[no-untyped-def]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return default_camera((600, 400), camera_xy_cart_m=(0.3, 0.0))


def _red_centre(img: np.ndarray) -> np.ndarray:
    m = (img[:, :, 0] > 200) & (img[:, :, 1] < 60)
    ys, xs = np.nonzero(m)
    return np.array([xs.mean(), ys.mean()])


def test_sim_camera_puts_a_plant_where_the_camera_model_says(tmp_path: Path, camera) -> None:  # type: ignore[no-untyped-def]
    field = load_field(_field(tmp_path, (1.5, 0.05)))
    sim = SimCamera(
        field_map=field,
        camera=camera,
        fps=10,
        speed_mps=0.5,
        start_x_m=1.1,
        exposure_ms=0,
        exposure_noise=0,
        realtime=False,
    )
    for _ in range(4):
        frame = sim.read()
        assert frame is not None
        x_cart = sim.cart_x_m_of_frame(frame.index)
        expected = camera.ground_to_pixel(np.array([[1.5 - x_cart, 0.05]]))[0]
        got = _red_centre(frame.image_rgb)
        assert np.linalg.norm(got - expected) < 1.5, (frame.index, got, expected)
    assert sim.cart_x_m_of_frame(frame.index) == pytest.approx(1.1 + 3 * 0.05)
    # The cart drives forward (+x): the plant moves down the image (image up = forward).
    assert sim.cart_x_at(1) > sim.cart_x_at(0)


def test_sim_camera_fast_render_matches_a_float_remap_with_reflected_sides(tmp_path: Path) -> None:
    """The fixed-point band render is the plain float remap of the whole field (reflected past
    the strip's sides), the cart rounded to a whole field pixel; and no black border."""
    rng = np.random.default_rng(3)
    field = load_field(_field(tmp_path, (1.5, 0.05)))
    texture = cv2.GaussianBlur(rng.integers(0, 255, (3000, 600, 3)).astype(np.uint8), (0, 0), 2)
    cv2.imwrite(str(field.path.parent / "f.png"), texture)
    field = load_field(field.path)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        wide = default_camera((600, 400), 0.7, camera_xy_cart_m=(0.3, 0.0))  # high: sees past both sides
    sim = SimCamera(
        field_map=field, camera=wide, fps=10, speed_mps=1.0, exposure_ms=0, exposure_noise=0, realtime=False
    )
    map_col, map_row0 = sim._float_maps
    assert map_col.min() < 0 and map_col.max() > 599  # the view really leaves the strip sideways
    past_end_m = (3000 - sim._band_row0 - sim._band_rows + 1) / field.px_per_m  # the band leaves the field
    for x_m in (0.0, 0.7371, past_end_m):
        got = sim._render(x_m).astype(int)
        shift = np.float32(round(x_m * field.px_per_m))
        ref = cv2.remap(
            field.load_image(), map_col, map_row0 + shift, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT
        )
        assert np.abs(got - ref).max() <= 2, x_m  # fixed-point interpolation: 1/32 px
        assert got.reshape(-1, 3).min(axis=0).max() > 0 and (got.sum(axis=2) == 0).mean() < 0.001


def test_sim_camera_ends_at_the_end_of_the_strip(tmp_path: Path, camera) -> None:  # type: ignore[no-untyped-def]
    field = load_field(_field(tmp_path, (1.0, 0.0), length_m=1.2))
    sim = SimCamera(field_map=field, camera=camera, fps=10, speed_mps=2.0, realtime=False)
    frames = 0
    while sim.read() is not None:
        frames += 1
    assert 0 < frames < 10
    # Two laps: the strip again from its start, same field, frame indices counting on.
    twice = SimCamera(field_map=field, camera=camera, fps=10, speed_mps=2.0, realtime=False, laps=2)
    xs = []
    while (f := twice.read()) is not None:
        xs.append((f.index, twice.cart_x_m_of_frame(f.index)))
    assert len(xs) == 2 * frames and twice.lap == 2
    assert [i for i, _ in xs] == list(range(2 * frames))
    assert xs[frames][1] == pytest.approx(0.0) and xs[frames - 1][1] > 0
    with pytest.raises(CameraError, match="laps"):
        SimCamera(
            field_map=field, camera=camera, fps=10, speed_mps=2.0, laps=2, cart_x_at_mono_ns=lambda t: 0.0
        )


def test_field_file_errors(tmp_path: Path) -> None:
    with pytest.raises(FieldError, match="no such field file"):
        load_field(tmp_path / "none.json")
    (tmp_path / "bad.json").write_text(
        json.dumps(
            {
                "format": "nutsedge-field",
                "version": 1,
                "image": "x.png",
                "px_per_m": 0,
                "length_m": 1,
                "width_m": 1,
            }
        )
    )
    with pytest.raises(FieldError, match="px_per_m must be > 0"):
        load_field(tmp_path / "bad.json")
    f = load_field(_field(tmp_path, (1.0, 0.0)))
    cv2.imwrite(str(tmp_path / "f.png"), np.zeros((10, 10, 3), np.uint8))
    with pytest.raises(FieldError, match="image is 10x10 px"):
        f.load_image()


def test_open_source_errors(tmp_path: Path, camera) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(CameraError, match="no field file"):
        open_sim_camera("sim:/nope/field.json", camera=camera, cfg=load_config(None, []), realtime=False)
    with pytest.raises(CameraError, match="opened by the simulator rig"):
        open_source("sim:default", camera=camera, fps=10)  # the production opener knows no simulator
    with pytest.raises(CameraError, match="no such file, folder or device"):
        open_source(str(tmp_path / "missing.mp4"), camera=camera, fps=10)
    (tmp_path / "empty").mkdir()
    with pytest.raises(CameraError, match="no images"):
        open_source(str(tmp_path / "empty"), camera=camera, fps=10)
    with pytest.raises(CameraError, match="cannot open"):
        open_source("/dev/video99", camera=camera, fps=10)


class ListSource:
    name = "list"

    def __init__(self, images: list[np.ndarray | None], fail_after: bool = False):
        self.images = list(images)
        self.closed = False

    def read(self) -> Frame | None:
        time.sleep(0.005)
        if not self.images:
            return None
        img = self.images.pop(0)
        if img is None:
            raise OSError("device unplugged")
        return Frame(index=0, image_rgb=img, t_mono_ns=time.monotonic_ns(), t_wall_ns=time.time_ns())

    def close(self) -> None:
        self.closed = True


def test_grabber_drops_bad_frames_and_keeps_the_newest(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    good = [rng.integers(0, 255, (40, 60, 3), dtype=np.uint8) for _ in range(3)]
    frames = [
        good[0],
        good[0],
        np.zeros((40, 50, 3), np.uint8),
        np.zeros((40, 60), np.uint8),
        np.zeros((0, 0, 3), np.uint8),
        good[1],
        good[2],
    ]
    g = FrameGrabber(source=ListSource(frames), size_wh=(60, 40)).start()
    deadline = time.monotonic() + 5
    while not g.stats.ended and time.monotonic() < deadline:
        time.sleep(0.01)
    latest = g.latest(timeout_s=1.0)
    g.close()
    assert latest is not None and np.array_equal(latest.image_rgb, good[2])
    assert g.stats.dropped == {"frozen": 1, "wrong_size": 1, "corrupt": 2}
    assert g.stats.replaced >= 1  # inference never works on a backlog


class GrabSource:
    """A source with grab/retrieve: each grab is a capture instant; develop makes its image."""

    name = "grab"

    def __init__(self, images: list[np.ndarray | None], delay_s: float = 0.002, develop_s: float = 0.0):
        self.images = list(images)
        self.developed: list[int] = []
        self.grabs = 0
        self.delay_s = delay_s
        self.develop_s = develop_s

    def grab(self) -> Grabbed | None:
        time.sleep(self.delay_s)
        if not self.images:
            return None
        img = self.images.pop(0)
        k = self.grabs
        self.grabs += 1

        def develop() -> np.ndarray:
            self.developed.append(k)
            time.sleep(self.develop_s)
            if img is None:
                raise OSError("sensor read-out failed")
            return img

        return Grabbed(index=k, t_mono_ns=time.monotonic_ns(), t_wall_ns=time.time_ns(), develop=develop)

    def read(self) -> Frame | None:
        raise AssertionError("a source with grab() is never read whole by the grabber")

    def close(self) -> None:
        pass


def test_grabber_develops_only_the_frames_it_hands_out() -> None:
    rng = np.random.default_rng(2)
    good = [rng.integers(0, 255, (40, 60, 3), dtype=np.uint8) for _ in range(2)]
    src = GrabSource([good[0]] * 50 + [good[1]])  # fifty grabs nobody takes, then the newest
    g = FrameGrabber(source=src, size_wh=(60, 40)).start()
    deadline = time.monotonic() + 5
    while not g.stats.ended and time.monotonic() < deadline:
        time.sleep(0.01)
    assert g.stats.frames == 51 and src.developed == []  # grabbed, none developed yet
    latest = g.latest(timeout_s=1.0)
    g.close()
    assert latest is not None and np.array_equal(latest.image_rgb, good[1]) and latest.index == 50
    assert src.developed == [50] and g.stats.replaced == 50


def test_grabber_skips_a_grab_that_fails_on_retrieval_and_waits_for_the_next() -> None:
    good = np.random.default_rng(3).integers(0, 255, (40, 60, 3), dtype=np.uint8)
    # A failed read-out, a wrong size, a good frame, each 0.3 s apart: inference is waiting.
    src = GrabSource([None, np.zeros((40, 50, 3), np.uint8), good], delay_s=0.3)
    g = FrameGrabber(source=src, size_wh=(60, 40)).start()
    frame = g.latest(timeout_s=3.0)
    g.close()
    assert frame is not None and frame.index == 2 and np.array_equal(frame.image_rgb, good)
    assert src.developed == [0, 1, 2]
    assert g.stats.dropped == {"retrieve_failed": 1, "wrong_size": 1} and g.stats.delivered == 1


def _grabber_with_a_stale_frame(n_frames: int, period_s: float) -> tuple[FrameGrabber, GrabSource]:
    """A grabber whose first frame (of ``n_frames``, one each ``period_s``) has waited ~0.1 s."""
    rng = np.random.default_rng(4)
    src = GrabSource(
        [rng.integers(0, 255, (40, 60, 3), dtype=np.uint8) for _ in range(n_frames)], delay_s=period_s
    )
    g = FrameGrabber(source=src, size_wh=(60, 40), nominal_period_s=period_s).start()
    assert wait_until(lambda: g.stats.frames >= 1, timeout_s=5)
    time.sleep(0.1)
    return g, src


def test_a_stale_newest_frame_is_passed_over_for_the_next_one() -> None:
    """The loop's turn comes 0.1 s after a frame of a 1.25 fps camera: with frames over 0.05 s old
    passed over, it waits for the next frame instead of working on one that has aged."""
    g, src = _grabber_with_a_stale_frame(3, period_s=0.8)
    try:
        frame = g.latest(timeout_s=3.0, fresh_periods=0.0625)
        assert frame is not None and frame.index == 1
        assert (time.monotonic_ns() - frame.t_mono_ns) / 1e9 < 0.4  # it has not aged a period
        assert g.stats.waited_for_fresh == 1 and g.stats.replaced == 1 and src.developed == [1]
    finally:
        g.close()


def test_a_frame_young_enough_is_taken_without_waiting() -> None:
    g, _ = _grabber_with_a_stale_frame(3, period_s=0.8)
    try:
        t0 = time.monotonic()
        frame = g.latest(timeout_s=3.0, fresh_periods=0.75)  # stale after 0.6 s; it is 0.1 s old
        assert frame is not None and frame.index == 0 and time.monotonic() - t0 < 0.4
        assert g.stats.waited_for_fresh == 0
    finally:
        g.close()


def test_a_frame_that_arrives_during_the_call_is_never_stale() -> None:
    """The loop waits for a frame: the one that comes is taken, however small the share."""
    rng = np.random.default_rng(6)
    src = GrabSource([rng.integers(0, 255, (40, 60, 3), dtype=np.uint8) for _ in range(3)], delay_s=0.3)
    g = FrameGrabber(source=src, size_wh=(60, 40), nominal_period_s=0.3).start()
    try:
        frame = g.latest(timeout_s=3.0, fresh_periods=1e-6)
        assert frame is not None and frame.index == 0 and g.stats.waited_for_fresh == 0
    finally:
        g.close()


def test_a_stale_frame_is_taken_after_all_when_the_next_is_late_or_never_comes() -> None:
    g, _ = _grabber_with_a_stale_frame(3, period_s=0.8)
    try:  # a camera slower than it says: its next frame is overdue by the nominal period already
        g.nominal_period_s = 0.06
        t0 = time.monotonic()
        frame = g.latest(timeout_s=3.0, fresh_periods=0.5)
        assert frame is not None and frame.index == 0 and g.stats.waited_for_fresh == 1
        assert time.monotonic() - t0 < 0.4
    finally:
        g.close()
    g, _ = _grabber_with_a_stale_frame(1, period_s=0.3)  # its only frame; the source ends ~0.2 s later
    try:
        g.nominal_period_s = 2.0
        t0 = time.monotonic()
        frame = g.latest(timeout_s=3.0, fresh_periods=0.01)  # waits for a newer one, up to ~3 s
        assert frame is not None and frame.index == 0 and g.stats.waited_for_fresh == 1
        assert time.monotonic() - t0 < 1.5  # the end of the source ended the wait
    finally:
        g.close()


def test_the_grabber_measures_the_period_of_a_camera_slower_than_configured() -> None:
    """Configured at 30 fps, the camera gives a frame each 0.2 s: the period that decides what is
    stale is the measured one, so the loop does not pass over every frame waiting for the next."""
    rng = np.random.default_rng(5)
    src = GrabSource([rng.integers(0, 255, (40, 60, 3), dtype=np.uint8) for _ in range(30)], delay_s=0.2)
    g = FrameGrabber(source=src, size_wh=(60, 40), nominal_period_s=1 / 30).start()
    try:
        assert g.period_s == pytest.approx(1 / 30)  # no intervals yet
        assert wait_until(lambda: g.stats.frames >= 6, timeout_s=5)
        assert g.period_s == pytest.approx(0.2, abs=0.05)
        assert g.latest(timeout_s=1.0) is not None
        n0 = g.stats.frames
        assert wait_until(lambda: g.stats.frames > n0, timeout_s=2, poll_s=0.002)
        time.sleep(0.05)  # 0.05 s old: stale by 30 fps (0.025 s), fresh by the measured 0.15 s
        frame = g.latest(timeout_s=1.0, fresh_periods=0.75)
        assert frame is not None and frame.index == n0 and g.stats.waited_for_fresh == 0
    finally:
        g.close()


def test_grabs_that_never_develop_make_the_camera_unhealthy() -> None:
    """Grabs keep coming but every read-out fails: no frame is handed out and the camera is not
    healthy (so the daemon stops its heartbeat), though the grabbing thread is alive."""
    # 4 s of grabs, each failing a read-out slower than the grabs: one is always waiting.
    src = GrabSource([None] * 2000, delay_s=0.002, develop_s=0.006)
    g = FrameGrabber(source=src, size_wh=(60, 40)).start()
    try:
        t0 = time.monotonic()
        assert g.latest(timeout_s=0.5) is None
        assert time.monotonic() - t0 < 2.0  # the time-out holds while failed grabs keep coming
        assert g.stats.frames > 10 and g.stats.dropped["retrieve_failed"] >= 1
        assert not g.healthy(max_age_s=5.0)
    finally:
        g.close()


def test_a_30_fps_sim_camera_renders_only_the_frames_taken(tmp_path: Path, camera) -> None:  # type: ignore[no-untyped-def]
    """The simulated camera paces grabs at its fps; a slower consumer gets the newest, rendered
    on retrieval, showing the cart where it was at the grab instant."""
    field = load_field(_field(tmp_path, (1.5, 0.05)))
    sim = SimCamera(
        field_map=field, camera=camera, fps=30, speed_mps=0.5, start_x_m=1.1, exposure_ms=0, exposure_noise=0
    )
    time.sleep(0.3)  # a model loading between the camera's opening and the first grab
    g = FrameGrabber(source=sim, size_wh=camera.image_size_wh).start()
    frames = []
    t0 = time.monotonic()
    while time.monotonic() - t0 < 0.6:
        f = g.latest(timeout_s=1.0)
        assert f is not None
        frames.append(f)
        time.sleep(0.1)  # a slow detector
    g.close()
    assert sim.frames_rendered == len(frames) and g.stats.frames >= 2 * len(frames)
    for f in frames:
        x_cart = sim.cart_x_m_of_frame(f.index)
        assert x_cart == pytest.approx(1.1 + 0.5 * f.index / 30)
        expected = camera.ground_to_pixel(np.array([[1.5 - x_cart, 0.05]]))[0]
        assert np.linalg.norm(_red_centre(f.image_rgb) - expected) < 1.5
    # Capture instants are the grab's pacing (1/30 s apart by index), not the render's, and the
    # clock starts at the first grab (no burst of catch-up frames after a slow start).
    a, b = frames[0], frames[-1]
    assert (b.t_mono_ns - a.t_mono_ns) / 1e9 == pytest.approx((b.index - a.index) / 30, abs=0.02)


def test_grabber_reconnects_a_lost_camera_with_backoff() -> None:
    img = np.random.default_rng(1).integers(0, 255, (20, 30, 3), dtype=np.uint8)
    opened: list[float] = []

    def reopen() -> ListSource:
        opened.append(time.monotonic())
        if len(opened) < 3:
            raise CameraError("still unplugged")
        return ListSource([img.copy()])

    g = FrameGrabber(
        source=ListSource([None]), size_wh=(30, 20), reopen=reopen, retry_initial_s=0.05, retry_max_s=0.2
    ).start()
    frame = g.latest(timeout_s=3.0)
    g.close()
    assert frame is not None
    assert g.stats.reconnects >= 1 and len(opened) >= 3
    assert opened[2] - opened[1] >= opened[1] - opened[0] - 0.01  # back-off grows


def test_image_folder_source(tmp_path: Path) -> None:
    for i in range(3):
        cv2.imwrite(str(tmp_path / f"{i}.png"), np.full((8, 8, 3), i * 50, np.uint8))
    (tmp_path / "3.png").write_bytes(b"broken")
    src = ImageFolderSource(tmp_path, fps=100)
    shapes = []
    while (f := src.read()) is not None:
        shapes.append(f.image_rgb.shape)
    assert shapes == [(8, 8, 3)] * 3 + [(0, 0, 3)]


def test_video_file_source_and_its_timestamps(tmp_path: Path, camera) -> None:  # type: ignore[no-untyped-def]
    path = tmp_path / "clip.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10, (600, 400))
    assert writer.isOpened()
    for i in range(5):
        writer.write(np.full((400, 600, 3), 40 * i, np.uint8))
    writer.release()
    src = open_source(str(path), camera=camera, fps=10)
    frames = []
    while (f := src.read()) is not None:
        frames.append(f)
    src.close()
    assert len(frames) == 5 and frames[0].image_rgb.shape == (400, 600, 3)
    assert all(b.t_mono_ns >= a.t_mono_ns for a, b in itertools.pairwise(frames))
    assert abs(int(frames[4].image_rgb.mean()) - 160) <= 3
