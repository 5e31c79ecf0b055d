"""A one-line progress bar on stderr (no dependency): count, rate, and what the caller adds."""

from __future__ import annotations

import sys
import time
from typing import TextIO


class Progress:
    """``with Progress(total, "synth") as p: p.update(1, loss=0.3)`` rewrites one line every 0.5 s on
    a terminal; into a file or a pipe (a log) it appends a whole line every 10 s instead, with no
    carriage returns."""

    def __init__(
        self, total: int, label: str, *, stream: TextIO | None = None, min_interval_s: float | None = None
    ):
        self.total = total
        self.label = label
        self.stream = stream or sys.stderr
        self.count = 0
        self.tty = is_tty(self.stream)
        self.min_interval_s = default_interval_s(self.tty) if min_interval_s is None else min_interval_s
        self._t0 = time.monotonic()
        self._last = 0.0

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *exc: object) -> None:
        self._print(force=True)
        if self.tty:
            self.stream.write("\n")
        self.stream.flush()

    @property
    def rate_per_s(self) -> float:
        return self.count / max(time.monotonic() - self._t0, 1e-9)

    def update(self, n: int = 1, **fields: float | str) -> None:
        self.count += n
        self._fields = fields
        self._print()

    def _print(self, force: bool = False) -> None:
        now = time.monotonic()
        if not force and now - self._last < self.min_interval_s:
            return
        self._last = now
        width = 24
        frac = self.count / self.total if self.total else 1.0
        bar = "#" * int(width * frac) + "." * (width - int(width * frac))
        extra = " ".join(
            f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}"
            for k, v in getattr(self, "_fields", {}).items()
        )
        line = f"{self.label} [{bar}] {self.count}/{self.total} {self.rate_per_s:.2f}/s {extra}".rstrip()
        self.stream.write(f"\r{line} " if self.tty else f"{line}\n")
        self.stream.flush()


TTY_INTERVAL_S = 0.5
LOG_INTERVAL_S = 10.0
"""How often a progress line is written: rewritten in place on a terminal, appended to a log."""


def is_tty(stream: TextIO) -> bool:
    """Whether ``stream`` is a terminal (a closed or fake stream counts as not one)."""
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError, OSError):
        return False


def default_interval_s(tty: bool) -> float:
    return TTY_INTERVAL_S if tty else LOG_INTERVAL_S
