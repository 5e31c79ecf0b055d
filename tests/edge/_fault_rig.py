"""Shared rig of the fault suite (tests/edge/test_faults_*.py): a daemon configured for loopback
tests, a camera whose faults a test scripts, and small helpers that bound every wait.

The scripted camera replaces only the frame source (``edge.parts.open_source`` is swapped for
the rig's ``open``); the grabber, the model, the link, the journal and the recorder are the
real ones.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from helpers.daemon import daemon_overrides

from calib.model import CameraModel
from edge.capture import CameraError, Frame
from edge.config import load_config
from edge.daemon import Daemon
from edge.field import DEFAULT_FIELD, load_field
from edge.journal import JournalContents, read_journal
from edge.sim.camera import SimCamera

FRAME_WH = (480, 320)
"""Smaller than the default 1200x800 (the tiny test model's input is 192x128 anyway): less CPU."""


def overrides(model: Path, run_dir: Path, *extra: str) -> list[str]:
    """Config overrides that make every detection a target, on the rig's smaller camera."""
    return daemon_overrides(model, run_dir, *extra, frame_wh=FRAME_WH)


def make_daemon(model: Path, run_dir: Path, *extra: str) -> Daemon:
    return Daemon(config=load_config(None, overrides(model, run_dir, *extra)), run_dir=run_dir)


def step_until(d: Daemon, cond: Callable[[], bool], timeout_s: float) -> bool:
    """Drive ``d.step()`` until ``cond()`` or the time-out; False if the daemon stopped or timed out."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if cond():
            return True
        if not d.step():
            return cond()
    return cond()


def step_for(d: Daemon, seconds: float) -> int:
    """Drive ``d.step()`` for ``seconds``; return the frames processed meanwhile."""
    before = d.stats.frames
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline and d.step():
        pass
    return d.stats.frames - before


def journal(run_dir: Path) -> JournalContents:
    return read_journal(run_dir / "targets.jsonl")


def sent_entries(run_dir: Path) -> list[dict[str, Any]]:
    return [e for e in journal(run_dir).entries if e["event"] == "sent"]


def assert_journal_matches_autopilot(run_dir: Path, received: list[dict[str, Any]]) -> None:
    """Every target the journal says was sent reached the autopilot, and nothing else did."""
    sent = sent_entries(run_dir)
    key = lambda tid, t: (int(tid), int(t))  # noqa: E731 - a one-line sort key
    assert sorted(key(m["target_id"], m["time_capture_usec"]) for m in received) == sorted(
        key(e["target_id"], e["capture_time_usec"]) for e in sent
    )


# ----------------------------------------------------------------------------- scripted camera

FAULTS = ("good", "corrupt_empty", "corrupt_dtype", "corrupt_grey", "wrong_size", "frozen", "raise", "none")


@dataclass
class ScriptedCamera:
    """A FrameSource over the demo field whose frames follow a script of ``(count, kind)`` phases
    (then good frames forever), paced at ``pace_fps`` of wall time.

    kinds: "good"; "corrupt_empty" (a 0x0 image), "corrupt_dtype" (float32), "corrupt_grey"
    (one channel); "wrong_size" (half the resolution); "frozen" (the last good image again,
    bit for bit); "raise" (the driver raises) and "none" (read returns None): the camera is lost,
    and ``open`` refuses to reopen it for ``down_s`` seconds.
    Every read has its own frame index, bad ones included (``bad_indices``).
    """

    camera: CameraModel
    script: list[tuple[int, str]]
    pace_fps: float = 20.0
    down_s: float = 0.0
    name: str = "scripted"
    bad_indices: set[int] = field(default_factory=set)
    good_indices: list[int] = field(default_factory=list)
    opens: int = 0
    lost_at: float | None = None
    returned_at: float | None = None
    _sim: SimCamera | None = None
    _kinds: Iterator[str] | None = None
    _index: int = 0
    _last_good: Frame | None = None
    _next_t: float = 0.0

    def __post_init__(self) -> None:
        for _, kind in self.script:
            assert kind in FAULTS, kind
        self._sim = SimCamera(
            field_map=load_field(DEFAULT_FIELD),
            camera=self.camera,
            fps=10.0,
            speed_mps=1.0,
            realtime=False,
        )
        self._kinds = iter([kind for count, kind in self.script for _ in range(count)])

    @property
    def script_done(self) -> bool:
        return self._kinds is None

    def open(self, spec: str, **_: Any) -> ScriptedCamera:
        """Stands in for ``edge.capture.open_source`` (the first open, and every reopen)."""
        if self.lost_at is not None and time.monotonic() < self.lost_at + self.down_s:
            raise CameraError(f"{spec}: scripted camera still unplugged")
        if self.lost_at is not None and self.returned_at is None:
            self.returned_at = time.monotonic()
        self.opens += 1
        return self

    def read(self) -> Frame | None:
        delay = self._next_t - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        self._next_t = time.monotonic() + 1.0 / self.pace_fps
        kind = "good" if self._kinds is None else next(self._kinds, None)
        if kind is None:
            self._kinds, kind = None, "good"
        if kind in ("raise", "none"):
            self.lost_at, self.returned_at = time.monotonic(), None
            if kind == "raise":
                raise OSError("scripted: VIDIOC_DQBUF: No such device")
            return None
        assert self._sim is not None
        good = self._sim.read()
        assert good is not None, "the demo field ended; shorten the script"
        k = self._index
        self._index += 1
        now_mono, now_wall = time.monotonic_ns(), time.time_ns()
        img: np.ndarray[Any, Any]
        if kind == "good":
            img = good.image_rgb
        elif kind == "corrupt_empty":
            img = np.zeros((0, 0, 3), np.uint8)
        elif kind == "corrupt_dtype":
            img = good.image_rgb.astype(np.float32)
        elif kind == "corrupt_grey":
            img = good.image_rgb[..., 0].copy()
        elif kind == "wrong_size":
            img = np.ascontiguousarray(good.image_rgb[::2, ::2])
        else:  # frozen
            assert self._last_good is not None, "a frozen frame needs a good one before it"
            img = self._last_good.image_rgb.copy()
        frame = Frame(index=k, image_rgb=img, t_mono_ns=now_mono, t_wall_ns=now_wall, origin=kind)
        if kind == "good":
            self._last_good = frame
            self.good_indices.append(k)
        else:
            self.bad_indices.add(k)
        return frame

    def close(self) -> None:
        pass


@contextmanager
def scripted_camera(
    monkeypatch: pytest.MonkeyPatch, daemon: Daemon, script: list[tuple[int, str]], **kw: Any
) -> Iterator[ScriptedCamera]:
    """Swap the daemon's camera for a scripted one (before ``start``). The camera source string
    must name a device (not ``sim:`` nor a folder) so that the daemon reconnects a lost camera."""
    from edge.parts import build_camera

    rig = ScriptedCamera(camera=build_camera(daemon.cfg), script=script, **kw)
    monkeypatch.setattr("edge.parts.open_source", rig.open)
    yield rig
