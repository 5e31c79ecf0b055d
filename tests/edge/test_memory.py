"""edge.memory: with glibc's mmap threshold fixed, freed frame-sized buffers leave the process."""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]

SCRIPT = textwrap.dedent(
    """
    import sys, numpy as np
    from edge.memory import fix_mmap_threshold, resident_mb as rss
    fixed = fix_mmap_threshold() if sys.argv[1] == "fix" else False
    a = np.ones(4_000_000 // 8); del a  # a freed mmapped block: glibc would raise its threshold
    keep = []
    for i in range(30):
        big = np.ones(3_000_000 // 8)  # a frame-sized buffer ...
        keep.append(np.ones(1000))  # ... and a small survivor, as the loop leaves behind
        del big
    r0 = rss()
    frames = [np.ones(3_000_000 // 8) for _ in range(20)]
    small = [np.ones(2000) for _ in range(20)]
    del frames
    print(fixed, rss() - r0)
    """
)


def _retained_mb(mode: str) -> tuple[bool, float]:
    run = subprocess.run(
        [sys.executable, "-c", SCRIPT, mode], cwd=REPO, capture_output=True, text=True, timeout=60, check=True
    )
    fixed, mb = run.stdout.split()
    return fixed == "True", float(mb)


def test_freed_frame_buffers_leave_the_process_once_the_threshold_is_fixed() -> None:
    fixed, retained_mb = _retained_mb("fix")
    assert fixed, "this machine's C library is glibc: mallopt must take the threshold"
    # 60 MB of frames freed: with the fix they all go back (without it, +6.1 MB stayed here).
    assert retained_mb < 2.0, retained_mb
