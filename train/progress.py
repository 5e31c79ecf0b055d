"""The one progress line on stderr (no dependency, no tqdm): rewritten in place with ``\\r`` on a
terminal; into a file or a pipe (a log) a whole line appended every 10 s instead, with no carriage
returns. ``Progress`` counts items (synth, import, eval); ``ProgressLine`` shows a training stage's
step, losses, image rate and ETA. Both write through one ``_Line``."""

from __future__ import annotations

import math
import sys
import time
from typing import TextIO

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


class _Line:
    """The stream, whether it is a terminal, and the throttle both bars share."""

    def __init__(self, *, stream: TextIO | None, min_interval_s: float | None) -> None:
        self.stream = stream or sys.stderr
        self.tty = is_tty(self.stream)
        self.min_interval_s = default_interval_s(self.tty) if min_interval_s is None else min_interval_s
        self._t0 = time.monotonic()
        self._last = 0.0

    def _due(self, now: float, *, force: bool = False) -> bool:
        """Whether a line is written at ``now`` (and, if so, that it was)."""
        if not force and now - self._last < self.min_interval_s:
            return False
        self._last = now
        return True

    def _write(self, line: str, *, tty_tail: str = "") -> None:
        self.stream.write(f"\r{line}{tty_tail}" if self.tty else f"{line}\n")
        self.stream.flush()


class Progress(_Line):
    """``with Progress(total, "synth") as p: p.update(1, loss=0.3)`` rewrites one line every 0.5 s on
    a terminal; into a file or a pipe (a log) it appends a whole line every 10 s instead, with no
    carriage returns."""

    def __init__(
        self, total: int, label: str, *, stream: TextIO | None = None, min_interval_s: float | None = None
    ):
        super().__init__(stream=stream, min_interval_s=min_interval_s)
        self.total = total
        self.label = label
        self.count = 0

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
        if not self._due(time.monotonic(), force=force):
            return
        width = 24
        frac = self.count / self.total if self.total else 1.0
        bar = "#" * int(width * frac) + "." * (width - int(width * frac))
        extra = " ".join(
            f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}"
            for k, v in getattr(self, "_fields", {}).items()
        )
        line = f"{self.label} [{bar}] {self.count}/{self.total} {self.rate_per_s:.2f}/s {extra}".rstrip()
        self._write(line, tty_tail=" ")


class ProgressLine(_Line):
    """``stage1 [ 120/1000] 12% loss 1.234 (mask 0.321) 3.1 img/s eta 4m`` on one rewritten line
    on a terminal; into a file or a pipe, one appended line every 10 s (no carriage returns)."""

    def __init__(self, *, stream: TextIO | None = None, min_interval_s: float | None = None) -> None:
        super().__init__(stream=stream, min_interval_s=min_interval_s)
        self._images = 0
        self._pending_newline = False

    def update(
        self,
        *,
        stage: str,
        step: int,
        total: int,
        losses: dict[str, float],
        images: int,
        steps_left: int | None = None,
    ) -> None:
        """``steps_left``: the steps this run will still take in this stage, when it stops before
        ``total`` (``--max-steps``); the ETA is for those (default ``total - step``)."""
        self._images += images
        now = time.monotonic()
        left = total - step if steps_left is None else min(steps_left, total - step)
        if not self._due(now, force=left <= 0):
            return
        rate = self._images / max(now - self._t0, 1e-9)
        eta_s = left * (images / rate) if rate > 0 else math.inf
        parts = " ".join(f"{k.removeprefix('loss_')} {v:.3f}" for k, v in losses.items() if k != "loss")
        eta = "?" if not math.isfinite(eta_s) else f"{eta_s:.0f}s" if eta_s < 120 else f"{eta_s / 60:.0f}m"
        stop = f" (stops at {step + left})" if left < total - step else ""
        line = (
            f"{stage} [{step:>6}/{total}] {100 * step / max(total, 1):3.0f}% "
            f"loss {losses.get('loss', float('nan')):.3f} ({parts}) {rate:.2f} img/s eta {eta}{stop}"
        )
        self._write(line)
        self._pending_newline = self.tty

    def close(self) -> None:
        if self._pending_newline:
            self.stream.write("\n")
        self.stream.flush()
