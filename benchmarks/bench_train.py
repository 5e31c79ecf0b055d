"""Training throughput (images/s) per backbone, input size and precision; writes JSON.

    .venv/bin/python benchmarks/bench_train.py                      # defaults below
    .venv/bin/python benchmarks/bench_train.py --sizes 640x427 --backbones mobilenet_v3_large_fpn

Each case: the model of configs/edge_kl_mbv3.toml (MobileNetV3) or configs/paper_r101_kl.toml
(ResNet-50/101) at the given input size, Mask R-CNN + KL loss, AdamW, a batch of drawn plants
(skeleton level, so the mask head and P_S targets are in the step); one warm-up step, then the
mean of ``--steps`` timed steps (forward, backward, optimiser). Results go to
benchmarks/results/bench_train.json with the machine's description.

``--nms-ceiling DATASET.json`` instead measures, on a dataset's *true* boxes and masks, the share
of plants with another plant's box at IoU > 0.5 and the recall left after box NMS at several
IoU thresholds and after mask-IoU suppression at 0.5 (train/model/suppression.py).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import tempfile
import time
import tomllib
from pathlib import Path
from typing import Any

import numpy as np
import torch

from train.coco import load_coco
from train.model.builders import build_model
from train.model.config import BACKBONES, ModelConfig, one_of
from train.training.config import PARTS
from train.training.data import SampleSpec, make_sample
from train.training.loop import forward_losses
from train.training.toy_dataset import write_toy_coco

ROOT = Path(__file__).resolve().parents[1]


def model_config(backbone: str, width_px: int, height_px: int) -> ModelConfig:
    name = "edge_kl_mbv3.toml" if backbone.startswith("mobilenet") else "paper_r101_kl.toml"
    table = tomllib.loads((ROOT / "configs" / name).read_text())["model"]
    cfg = ModelConfig.from_table(table)
    return dataclasses.replace(
        cfg,
        backbone=one_of(backbone, BACKBONES, "model.backbone"),
        input_width_px=width_px,
        input_height_px=height_px,
    )


def bench_case(
    backbone: str, width_px: int, height_px: int, precision: str, *, batch: int, steps: int, data_dir: Path
) -> dict[str, Any]:
    cfg = model_config(backbone, width_px, height_px)
    torch.manual_seed(0)
    model = build_model(cfg)
    model.train()
    opt = torch.optim.AdamW(model.parameters(), lr=1e-4)
    json_path = write_toy_coco(
        data_dir / f"{width_px}x{height_px}",
        n_images=batch,
        width_px=width_px,
        height_px=height_px,
        level="skeleton",
        plants_per_image=(3, 6),
        leaf_width_px=max(3, width_px // 100),
    )
    spec = SampleSpec(width_px=width_px, height_px=height_px)
    samples = [make_sample(r, spec) for r in load_coco(json_path)]
    images, targets = [s[0] for s in samples], [s[1] for s in samples]
    dtype = torch.bfloat16 if precision == "bf16" else None
    times = []
    for i in range(steps + 1):
        t0 = time.perf_counter()
        total, logged = forward_losses(model, images, targets, parts=PARTS, device="cpu", amp_dtype=dtype)
        opt.zero_grad(set_to_none=True)
        total.backward()
        opt.step()
        if i > 0:
            times.append(time.perf_counter() - t0)
    mean_s = sum(times) / len(times)
    return {
        "backbone": backbone,
        "input_px": [width_px, height_px],
        "precision": precision,
        "batch": batch,
        "timed_steps": steps,
        "seconds_per_step": round(mean_s, 3),
        "images_per_s": round(batch / mean_s, 3),
        "last_loss": round(logged["loss"], 4),
    }


def nms_ceiling(dataset_json: Path) -> dict[str, Any]:
    from train.model.suppression import box_nms_recall_ceiling, mask_nms_recall_ceiling, overlap_share

    recs = load_coco(dataset_json)
    boxes = [
        torch.tensor([i.box_xyxy_px for i in r.instances], dtype=torch.float32).reshape(-1, 4) for r in recs
    ]
    out: dict[str, Any] = {
        "dataset": str(dataset_json),
        "images": len(recs),
        "plants": sum(len(r.instances) for r in recs),
        "share_with_neighbour_box_iou_gt_0.5": round(overlap_share(boxes, 0.5), 4),
        "box_nms_recall_ceiling": {
            str(t): round(box_nms_recall_ceiling(boxes, t), 4) for t in (0.5, 0.6, 0.7, 0.8)
        },
    }
    if all(i.mask is not None for r in recs for i in r.instances):
        masks = [
            torch.from_numpy(np.stack([np.asarray(i.mask, bool) for i in r.instances]))
            if r.instances
            else torch.zeros(0, 1, 1)
            for r in recs
        ]
        out["mask_nms_recall_ceiling"] = {
            str(t): round(mask_nms_recall_ceiling(masks, t), 4) for t in (0.3, 0.5)
        }
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--backbones", default="mobilenet_v3_large_fpn,resnet50_fpn,resnet101_fpn")
    ap.add_argument("--sizes", default="640x427,1200x800")
    ap.add_argument("--precisions", default="fp32,bf16")
    ap.add_argument("--batch", type=int, default=2)
    ap.add_argument("--steps", type=int, default=2)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "bench_train.json")
    ap.add_argument(
        "--nms-ceiling", type=Path, metavar="DATASET_JSON", help="measure the NMS recall ceiling only"
    )
    args = ap.parse_args()
    if args.nms_ceiling is not None:
        doc_nms = nms_ceiling(args.nms_ceiling)
        print(json.dumps(doc_nms, indent=2))
        out = args.out.with_name("nms_ceiling.json")
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(doc_nms, indent=2))
        return 0
    torch.set_num_threads(args.threads)
    results = []
    with tempfile.TemporaryDirectory() as tmp:
        for size in args.sizes.split(","):
            w, h = (int(v) for v in size.split("x"))
            for backbone in args.backbones.split(","):
                for precision in args.precisions.split(","):
                    r = bench_case(
                        backbone, w, h, precision, batch=args.batch, steps=args.steps, data_dir=Path(tmp)
                    )
                    print(json.dumps(r), flush=True)
                    results.append(r)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    doc = {
        "machine": {
            "platform": platform.platform(),
            "processor": platform.processor(),
            "cpu_count": os.cpu_count(),
            "torch_threads": args.threads,
            "torch": torch.__version__,
            "cuda": torch.cuda.get_device_name(0) if torch.cuda.is_available() else None,
        },
        "results": results,
    }
    args.out.write_text(json.dumps(doc, indent=2))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
