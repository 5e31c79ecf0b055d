"""What a person watches: a stderr progress line, ``losses.jsonl`` and a ``losses.png`` plot.

No tqdm, no matplotlib: the line is rewritten with ``\\r``; the plot is drawn with cv2.
"""

from __future__ import annotations

import json
import math
import sys
import time
from pathlib import Path
from typing import TextIO

import cv2
import numpy as np

from train.progress import default_interval_s, is_tty

COLOURS_BGR = (
    (40, 40, 40),
    (200, 80, 0),
    (0, 140, 0),
    (0, 0, 200),
    (160, 0, 160),
    (0, 150, 200),
    (120, 120, 0),
)


class ProgressLine:
    """``stage1 [ 120/1000] 12% loss 1.234 (mask 0.321) 3.1 img/s eta 4m`` on one rewritten line
    on a terminal; into a file or a pipe, one appended line every 10 s (no carriage returns)."""

    def __init__(self, *, stream: TextIO | None = None, min_interval_s: float | None = None) -> None:
        self.stream = stream or sys.stderr
        self.tty = is_tty(self.stream)
        self.min_interval_s = default_interval_s(self.tty) if min_interval_s is None else min_interval_s
        self._last = 0.0
        self._t0 = time.monotonic()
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
        if now - self._last < self.min_interval_s and left > 0:
            return
        self._last = now
        rate = self._images / max(now - self._t0, 1e-9)
        eta_s = left * (images / rate) if rate > 0 else math.inf
        parts = " ".join(f"{k.removeprefix('loss_')} {v:.3f}" for k, v in losses.items() if k != "loss")
        eta = "?" if not math.isfinite(eta_s) else f"{eta_s:.0f}s" if eta_s < 120 else f"{eta_s / 60:.0f}m"
        stop = f" (stops at {step + left})" if left < total - step else ""
        line = (
            f"{stage} [{step:>6}/{total}] {100 * step / max(total, 1):3.0f}% "
            f"loss {losses.get('loss', float('nan')):.3f} ({parts}) {rate:.2f} img/s eta {eta}{stop}"
        )
        self.stream.write(f"\r{line}" if self.tty else f"{line}\n")
        self.stream.flush()
        self._pending_newline = self.tty

    def close(self) -> None:
        if self._pending_newline:
            self.stream.write("\n")
        self.stream.flush()


def append_jsonl(path: Path, row: dict[str, object]) -> None:
    """Append one JSON line and flush (a killed run keeps what it logged)."""
    with path.open("a") as f:
        f.write(json.dumps(row) + "\n")
        f.flush()


def read_jsonl(path: Path) -> list[dict[str, object]]:
    if not path.is_file():
        return []
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def truncate_jsonl_after_step(path: Path, global_step: int) -> None:
    """Drop rows logged after ``global_step`` (a resumed run rewrites them)."""
    rows = [r for r in read_jsonl(path) if int(r.get("step", 0)) <= global_step]  # type: ignore[call-overload]
    path.write_text("".join(json.dumps(r) + "\n" for r in rows))


def plot_losses(
    rows: list[dict[str, object]], out_png: Path, *, width_px: int = 900, height_px: int = 500
) -> None:
    """Per-step losses (log scale, one colour per term, legend) as a PNG drawn with cv2."""
    img = np.full((height_px, width_px, 3), 255, np.uint8)
    keys = sorted({k for r in rows for k in r if k.startswith("loss")})
    pts: dict[str, list[tuple[float, float]]] = {k: [] for k in keys}
    for r in rows:
        for k in keys:
            v = r.get(k)
            if isinstance(v, (int, float)) and v > 0 and math.isfinite(v):
                pts[k].append((float(r["step"]), math.log10(v)))  # type: ignore[arg-type]
    allp = [p for v in pts.values() for p in v]
    left, right, top, bottom = 70, 180, 20, 40
    cv2.rectangle(img, (left, top), (width_px - right, height_px - bottom), (0, 0, 0), 1)
    if allp:
        x0, x1 = min(p[0] for p in allp), max(p[0] for p in allp)
        y0, y1 = min(p[1] for p in allp), max(p[1] for p in allp)
        x1, y1 = (x1 if x1 > x0 else x0 + 1), (y1 if y1 > y0 else y0 + 1)

        def to_px(x: float, y: float) -> tuple[int, int]:
            u = left + (x - x0) / (x1 - x0) * (width_px - right - left)
            v = height_px - bottom - (y - y0) / (y1 - y0) * (height_px - bottom - top)
            return int(u), int(v)

        for i, k in enumerate(keys):
            c = COLOURS_BGR[i % len(COLOURS_BGR)]
            poly = np.array([to_px(x, y) for x, y in pts[k]], np.int32)
            if len(poly) > 1:
                cv2.polylines(img, [poly], False, c, 2 if k == "loss" else 1, cv2.LINE_AA)
            cv2.putText(
                img, k, (width_px - right + 10, top + 20 + 20 * i), cv2.FONT_HERSHEY_SIMPLEX, 0.45, c, 1
            )
        for frac in (0.0, 0.5, 1.0):
            y = y0 + frac * (y1 - y0)
            _, v = to_px(x0, y)
            cv2.putText(img, f"{10**y:.3g}", (5, v + 4), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1)
        cv2.putText(
            img, f"step {x0:.0f}", (left, height_px - 15), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1
        )
        cv2.putText(
            img,
            f"{x1:.0f}",
            (width_px - right - 40, height_px - 15),
            cv2.FONT_HERSHEY_SIMPLEX,
            0.45,
            (0, 0, 0),
            1,
        )
    tmp = out_png.with_suffix(".tmp.png")
    cv2.imwrite(str(tmp), img)
    tmp.replace(out_png)
