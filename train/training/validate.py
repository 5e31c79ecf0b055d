"""Per-epoch validation: box precision / recall at IoU ≥ 0.5 and mean mask IoU of matches.

A stand-in until the evaluation issue's metrics (r_IoU, C_s, R_a, eq. (7)-(11)) exist; the loop
calls :func:`validate` through one function so swapping it is a one-line change.
"""

from __future__ import annotations

import torch
from torch import nn
from torchvision.ops import box_iou

from train.training.data import DetectionDataset, make_sample


@torch.no_grad()
def validate(
    model: nn.Module,
    dataset: DetectionDataset,
    *,
    device: str = "cpu",
    score_thresh: float = 0.5,
    iou_thresh: float = 0.5,
    max_images: int = 0,
) -> dict[str, float]:
    """Greedy one-to-one matching of detections (score ≥ score_thresh) to true boxes per image."""
    was_training = model.training
    model.eval()
    tp = fp = fn = 0
    mask_ious: list[float] = []
    n = len(dataset) if max_images <= 0 else min(max_images, len(dataset))
    for i in range(n):
        image, target = make_sample(dataset.records[i], dataset.spec)  # never flipped
        out = model([image.to(device)])[0]
        keep = out["scores"] >= score_thresh
        pred = out["boxes"][keep].cpu()
        gt = target["boxes"]
        matched_gt: set[int] = set()
        if len(pred) and len(gt):
            iou = box_iou(pred, gt)
            for p in range(len(pred)):
                cand = [(float(iou[p, g]), g) for g in range(len(gt)) if g not in matched_gt]
                best = max(cand, default=(0.0, -1))
                if best[0] >= iou_thresh:
                    matched_gt.add(best[1])
                    tp += 1
                    if "masks" in out and "masks" in target:
                        pm = out["masks"][keep][p, 0].cpu() > 0.5
                        gm = target["masks"][best[1]].bool()
                        union = (pm | gm).sum().item()
                        mask_ious.append((pm & gm).sum().item() / union if union else 0.0)
                else:
                    fp += 1
        else:
            fp += len(pred)
        fn += len(gt) - len(matched_gt)
    model.train(was_training)
    return {
        "precision": tp / (tp + fp) if tp + fp else 0.0,
        "recall": tp / (tp + fn) if tp + fn else 0.0,
        "mask_iou": sum(mask_ious) / len(mask_ious) if mask_ious else float("nan"),
        "images": float(n),
    }
