"""Process-wide memory habits of the on-cart daemon.

glibc raises its mmap threshold dynamically (up to 32 MiB) each time a large mmapped block is
freed; after that, the daemon's many short-lived 1200×800 frame buffers (2.9 MB each: render,
blur, letterbox, JPEG scale) come from the heap, which fragments and stays resident. A fixed
128 KiB threshold returns every such buffer to the kernel when it is freed. Measured here with
the default Rerun recording, ``nutsedge run --max-frames 40`` (``/usr/bin/time -f %M``): peak
RSS 465 MB with glibc's own threshold, 413 MB with ``MALLOC_MMAP_THRESHOLD_=131072`` in the
environment, 411 MB with this call (the shipped model of the time; step 2781 for the last).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import logging
import os

LOG = logging.getLogger(__name__)

M_MMAP_THRESHOLD = -3  # glibc's mallopt parameter number (malloc.h)
MMAP_THRESHOLD_BYTES = 128 * 1024


def fix_mmap_threshold(threshold_bytes: int = MMAP_THRESHOLD_BYTES) -> bool:
    """Fix glibc's mmap threshold (which also turns its dynamic adjustment off); False, and
    nothing changed, where the C library is not glibc or refuses."""
    name = ctypes.util.find_library("c")
    if name is None:
        return False
    try:
        libc = ctypes.CDLL(name)
        mallopt = libc.mallopt
    except (OSError, AttributeError):  # not glibc (musl has no mallopt)
        return False
    mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
    mallopt.restype = ctypes.c_int
    ok = bool(mallopt(M_MMAP_THRESHOLD, threshold_bytes))
    if not ok:
        LOG.warning("mallopt(M_MMAP_THRESHOLD, %d) refused; memory use may be higher", threshold_bytes)
    return ok


def resident_mb() -> float:
    """This process's resident set size now, in MB (Linux: /proc/self/statm)."""
    with open("/proc/self/statm") as f:
        pages = int(f.read().split()[1])
    return pages * os.sysconf("SC_PAGE_SIZE") / 1e6


def thread_count() -> int:
    """This process's threads now (Linux: /proc/self/status); a leak of SDK streams shows here."""
    with open("/proc/self/status") as f:
        return int(next(line for line in f if line.startswith("Threads:")).split()[1])


__all__ = ["fix_mmap_threshold", "resident_mb", "thread_count"]
