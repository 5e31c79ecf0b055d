"""What a person reads after a run: ``losses.jsonl`` and a ``losses.png`` plot (drawn with cv2, no
matplotlib). The stderr progress line is ``train.progress.ProgressLine``.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import cv2
import numpy as np

COLOURS_BGR = (
    (40, 40, 40),
    (200, 80, 0),
    (0, 140, 0),
    (0, 0, 200),
    (160, 0, 160),
    (0, 150, 200),
    (120, 120, 0),
)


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
