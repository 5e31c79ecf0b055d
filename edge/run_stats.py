"""What a run counts (frames, detections, targets sent and dropped by reason, latency per stage),
bounded so that memory stays flat over days; ``summary`` is the run's ``summary.json``."""

from __future__ import annotations

import time
from collections import Counter, deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np

STATS_WINDOW = 10_000
"""Frames the latency percentiles of the summary are taken over."""
RECENT_CAPTURES = 16
"""Capture times kept (the daemon's frame intervals)."""


@dataclass
class RunStats:
    """The counts of one run (``Daemon.stats``)."""

    frames: int = 0
    last_frame_index: int = -1
    first_capture_ns: int | None = None
    last_capture_ns: int | None = None
    detections: int = 0
    plants: int = 0
    sent: int = 0
    dropped: Counter[str] = field(default_factory=Counter)
    model_output_dropped: Counter[str] = field(default_factory=Counter)
    """Frames whose model output failed ``edge.inference.check_outputs``, by reason."""
    latency_ms: deque[float] = field(default_factory=lambda: deque(maxlen=STATS_WINDOW))
    """The last STATS_WINDOW frames (a daemon runs for days: bounded, so memory stays flat)."""
    stage_ms: dict[str, deque[float]] = field(default_factory=dict)
    capture_ns: deque[int] = field(default_factory=lambda: deque(maxlen=RECENT_CAPTURES))
    """Capture times (monotonic ns) of the last frames processed."""
    t_start: float = field(default_factory=time.monotonic)

    def count_frame(
        self,
        *,
        frame_index: int,
        t_capture_ns: int,
        detections: int,
        plants: int,
        timings_ms: dict[str, float],
    ) -> None:
        """One processed frame: its detections, the plants seen so far and its stage timings
        (``capture_to_targets`` is the latency the summary's percentiles are of)."""
        self.frames += 1
        self.last_frame_index = frame_index
        if self.first_capture_ns is None:
            self.first_capture_ns = t_capture_ns
        self.last_capture_ns = t_capture_ns
        self.capture_ns.append(t_capture_ns)
        self.detections += detections
        self.plants = plants
        self.latency_ms.append(timings_ms["capture_to_targets"])
        for k, v in timings_ms.items():
            self.stage_ms.setdefault(k, deque(maxlen=STATS_WINDOW)).append(v)

    def processing_fps(self) -> float:
        """Frames processed per second of camera time (first to last frame processed)."""
        if self.first_capture_ns is None or self.last_capture_ns is None or self.frames < 2:
            return 0.0
        return (self.frames - 1) / max((self.last_capture_ns - self.first_capture_ns) / 1e9, 1e-9)

    def summary(self) -> dict[str, Any]:
        dt = max(time.monotonic() - self.t_start, 1e-9)
        lat = np.array(self.latency_ms) if self.latency_ms else np.zeros(1)
        return {
            "frames": self.frames,
            "last_frame_index": self.last_frame_index,
            "fps": round(self.processing_fps(), 2),
            "detections": self.detections,
            "plants": self.plants,
            "targets_sent": self.sent,
            "targets_dropped": dict(self.dropped),
            "model_output_dropped": dict(self.model_output_dropped),
            "latency_ms_p50": round(float(np.percentile(lat, 50)), 1),
            "latency_ms_p95": round(float(np.percentile(lat, 95)), 1),
            "stage_ms_p50": {k: round(float(np.median(v)), 2) for k, v in self.stage_ms.items() if v},
            "seconds": round(dt, 1),
        }
