"""What a test bench puts around the loop (issue 14): the daemon sees the simulator only through
this protocol, so the production loop imports nothing simulated. ``edge.sim.rig.SimRig`` is the
one implementation (``edge.parts.build_rig`` makes it from the config)."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Protocol

from calib.model import CameraModel
from edge.capture import FrameSource
from edge.recording import Recorder


class Rig(Protocol):
    def open_camera(self, camera: CameraModel) -> FrameSource | None:
        """The rig's camera, or None when the configured camera is a real one (CameraError)."""
        ...

    def open_autopilot(self, signing_key: bytes | None) -> str | None:
        """The URL of the rig's autopilot, or None when the configured link is a real one."""
        ...

    def start(self) -> None:
        """Called just before the camera's first frame is awaited (the simulated cart moves)."""
        ...

    def on_frame(self, recorder: Recorder, *, t_capture_ns: int, s_capture_m: float) -> None:
        """Called for each processed frame with its capture instant and odometry."""
        ...

    def finish(
        self,
        *,
        first_capture_ns: int | None,
        last_capture_ns: int | None,
        camera: CameraModel,
        run_dir: Path,
        recorder: Recorder | None,
    ) -> dict[str, Any] | None:
        """After the run, before the recorder closes: the run's score, if the rig keeps one."""
        ...

    def close(self) -> None: ...
