"""Duplicate suppression that keeps overlapping plants, and the recall ceiling NMS imposes.

Box NMS at IoU 0.5 removes a true plant whenever another plant's box overlaps it that much; on
one synthetic set 22 % of plants had such a neighbour and NMS on the *true* boxes kept only 89 %
(DESIGN.md). Mask-aware suppression compares the instances' masks instead: two plants whose boxes
overlap rarely share most of their leaf pixels, while two detections of one plant do.
"""

from __future__ import annotations

import torch
from torchvision.models.detection.roi_heads import paste_masks_in_image
from torchvision.ops import box_iou, nms


def greedy_nms_from_iou(iou: torch.Tensor, scores: torch.Tensor, iou_thresh: float) -> torch.Tensor:
    """Indices kept by greedy NMS (highest score first) over a precomputed IoU matrix [N, N].

    A detection is dropped when its IoU with an already kept one is > iou_thresh. Returns
    LongTensor[K] sorted by descending score; empty input gives an empty result.
    """
    n = scores.shape[0]
    if n == 0:
        return torch.zeros(0, dtype=torch.int64, device=scores.device)
    order = torch.argsort(scores, descending=True)
    suppressed = torch.zeros(n, dtype=torch.bool, device=scores.device)
    keep: list[int] = []
    iou_sorted = iou[order][:, order]
    for i in range(n):
        if suppressed[i]:
            continue
        keep.append(i)
        suppressed |= iou_sorted[i] > iou_thresh
    return order[torch.tensor(keep, dtype=torch.int64, device=scores.device)]


def mask_iou_matrix(
    boxes_xyxy_px: torch.Tensor,
    mask_probs: torch.Tensor,
    image_hw: tuple[int, int],
    *,
    scale: float = 0.25,
    prob_thresh: float = 0.5,
) -> torch.Tensor:
    """IoU [N, N] of the instances' binarised masks pasted into a ``scale``-reduced image.

    boxes_xyxy_px: [N, 4]; mask_probs: FloatTensor[N, 1, M, M] (RoI masks, probabilities).
    Pasting at 1/4 resolution keeps this a few ms for 100 detections at 1200×800.
    """
    n = boxes_xyxy_px.shape[0]
    if n == 0:
        return boxes_xyxy_px.new_zeros((0, 0))
    h = max(int(round(image_hw[0] * scale)), 1)
    w = max(int(round(image_hw[1] * scale)), 1)
    pasted = paste_masks_in_image(mask_probs, boxes_xyxy_px * scale, (h, w), padding=1)
    flat = (pasted.reshape(n, -1) > prob_thresh).float()
    inter = flat @ flat.T
    area = flat.sum(1)
    union = area[:, None] + area[None, :] - inter
    return torch.where(union > 0, inter / union.clamp(min=1.0), torch.zeros_like(inter))


def mask_nms(
    boxes_xyxy_px: torch.Tensor,
    scores: torch.Tensor,
    mask_probs: torch.Tensor,
    image_hw: tuple[int, int],
    iou_thresh: float,
) -> torch.Tensor:
    """Greedy suppression by mask IoU (> iou_thresh) instead of box IoU: LongTensor[K] kept."""
    iou = mask_iou_matrix(boxes_xyxy_px, mask_probs, image_hw)
    return greedy_nms_from_iou(iou, scores, iou_thresh)


def box_nms_recall_ceiling(
    boxes_per_image: list[torch.Tensor], iou_thresh: float, *, draws: int = 5, seed: int = 0
) -> float:
    """Share of true boxes that survive box NMS at iou_thresh when each is detected perfectly.

    Scores are random (seeded, averaged over ``draws``): a perfect detector's duplicates are
    ordered arbitrarily. boxes_per_image: one FloatTensor[N_i, 4] xyxy per image. Returns 1.0 for
    no boxes.
    """
    gen = torch.Generator().manual_seed(seed)
    total = sum(int(b.shape[0]) for b in boxes_per_image)
    if total == 0:
        return 1.0
    kept = 0
    for _ in range(draws):
        for boxes in boxes_per_image:
            if boxes.shape[0] == 0:
                continue
            scores = torch.rand(boxes.shape[0], generator=gen)
            kept += int(nms(boxes.float(), scores, iou_thresh).numel())
    return kept / (total * draws)


def mask_nms_recall_ceiling(
    masks_per_image: list[torch.Tensor], iou_thresh: float, *, draws: int = 5, seed: int = 0
) -> float:
    """As :func:`box_nms_recall_ceiling`, suppressing by the true masks' IoU (BoolTensor[N_i, H, W])."""
    gen = torch.Generator().manual_seed(seed)
    total = sum(int(m.shape[0]) for m in masks_per_image)
    if total == 0:
        return 1.0
    kept = 0
    for masks in masks_per_image:
        n = masks.shape[0]
        if n == 0:
            continue
        flat = masks.reshape(n, -1).float()
        inter = flat @ flat.T
        area = flat.sum(1)
        union = (area[:, None] + area[None, :] - inter).clamp(min=1.0)
        iou = inter / union
        for _ in range(draws):
            kept += int(greedy_nms_from_iou(iou, torch.rand(n, generator=gen), iou_thresh).numel())
    return kept / (total * draws)


def overlap_share(boxes_per_image: list[torch.Tensor], iou_thresh: float = 0.5) -> float:
    """Share of true boxes with another true box of the same image at IoU > iou_thresh."""
    total = sum(int(b.shape[0]) for b in boxes_per_image)
    if total == 0:
        return 0.0
    hit = 0
    for boxes in boxes_per_image:
        if boxes.shape[0] < 2:
            continue
        iou = box_iou(boxes.float(), boxes.float())
        iou.fill_diagonal_(0.0)
        hit += int((iou > iou_thresh).any(dim=1).sum())
    return hit / total
