"""The time estimate printed before a study starts: a probe of each backbone's s/step here."""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from train.tables.rows import dumps_toml

# --------------------------------------------------------------------------------------------
# Time estimate
# --------------------------------------------------------------------------------------------


def probe_seconds_per_step(doc: Mapping[str, Any], *, steps: int, tmp_dir: Path) -> float:
    """Time ``steps`` training steps (after one warm-up) of the config in ``doc`` on drawn images
    at its input size on the device training will use: the seconds a step costs here, now."""
    import torch

    from train.model.builders import build_model
    from train.training.config import load_config
    from train.training.loop import forward_losses, resolve_precision

    tmp_dir.mkdir(parents=True, exist_ok=True)
    p = tmp_dir / "probe.toml"
    p.write_text(dumps_toml(doc))
    cfg = load_config(p)
    if cfg.train.num_threads:
        torch.set_num_threads(cfg.train.num_threads)
    torch.manual_seed(0)
    device = "cuda" if torch.cuda.is_available() else "cpu"
    model = build_model(cfg.model).train().to(device)
    amp, _ = resolve_precision(cfg.train.precision, device)
    h, w = cfg.model.input_height_px, cfg.model.input_width_px
    images = [torch.rand(3, h, w) for _ in range(cfg.train.batch_size)]
    box = torch.tensor([[w * 0.2, h * 0.2, w * 0.6, h * 0.7], [w * 0.5, h * 0.1, w * 0.9, h * 0.5]])
    masks = torch.zeros(2, h, w, dtype=torch.uint8)
    for i, b in enumerate(box.int().tolist()):
        masks[i, b[1] : b[3], b[0] : b[2]] = 1
    target = {
        "boxes": box,
        "labels": torch.ones(2, dtype=torch.int64),
        "has_mask": torch.tensor(True),
        "masks": masks,
    }
    opt = torch.optim.SGD([q for q in model.parameters() if q.requires_grad], lr=1e-4)
    times = []
    for _ in range(steps + 1):
        t0 = time.perf_counter()
        loss, _ = forward_losses(
            model,
            images,
            [dict(target) for _ in images],
            parts=("backbone", "rpn", "box_head", "mask_head"),
            device=device,
            amp_dtype=amp,
        )
        opt.zero_grad()
        loss.backward()
        opt.step()
        if device == "cuda":
            torch.cuda.synchronize()
        times.append(time.perf_counter() - t0)
    return float(np.median(times[1:])) if steps else times[0]


@dataclass(frozen=True, kw_only=True)
class Estimate:
    seconds_per_step: dict[str, float]
    train_s: float
    synth_s: float
    eval_s: float

    @property
    def total_s(self) -> float:
        return self.train_s + self.synth_s + self.eval_s

    def text(self) -> str:
        per = ", ".join(f"{k} {v:.2f} s/step" for k, v in self.seconds_per_step.items())
        return (
            f"time estimate: {self.total_s / 60:.1f} min = training {self.train_s / 60:.1f} min (probe: {per}) "
            f"+ synthesis {self.synth_s / 60:.1f} min + evaluation {self.eval_s / 60:.1f} min "
            "(steps still to run × probed s/step; the CPU's other load at probe time is included)"
        )
