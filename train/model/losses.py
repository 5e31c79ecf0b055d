"""Mask-branch losses: per-pixel cross entropy (eq. (5)) and the Bernoulli KL divergence against
the NSPM P_S (eq. (6)), paper III-B.2.

Both are pure functions over tensors, averaged the way torchvision's ``maskrcnn_loss`` averages:
the mean over every pixel of every positive RoI (one scalar per batch), and
``mask_logits.sum() * 0`` when there is nothing to supervise (no positive RoI, or no image with
mask-level annotation), so the graph still reaches the mask head's parameters (DDP needs that).

KL, sign and end points. Eq. (6) prints ``L_KL = -Σ p1 log(p1 / p2)``; the minus sign is a typo:
KL(p1 || p2) = Σ p1 log(p1 / p2) ≥ 0 is what must be *minimised* (with the minus sign the loss
would be maximised by predicting the opposite of P_S). The paper also writes only the "nutsedge"
term of each pixel; a mask logit is a per-pixel Bernoulli, so we use the full Bernoulli KL

    KL(p || q) = p log(p / q) + (1 - p) log((1 - p) / (1 - q)),   q = sigmoid(logit),

which is eq. (6) summed over both outcomes of each pixel, the same way eq. (5) in torchvision is
the two-outcome BCE. It is computed from logits, stably:

    KL = BCE_with_logits(logit, p) + xlogy(p, p) + xlogy(1 - p, 1 - p)

with 0 · log 0 = 0 (``torch.xlogy``), so p = 0 and p = 1 (outside the instance box, on a midrib)
are exact and finite. The two entropy terms do not depend on the logit: the gradient of KL with
respect to the logit is exactly BCE's, sigmoid(logit) - p, and on a binary target KL equals CE.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torchvision.ops import roi_align


def bernoulli_kl_with_logits(logits: torch.Tensor, p_target: torch.Tensor) -> torch.Tensor:
    """Per-element Bernoulli KL(p || sigmoid(logits)) (eq. (6), sign corrected), same shape as input.

    logits: FloatTensor[...]; p_target: FloatTensor[...] in [0, 1]. Computed in float32.
    """
    x = logits.float()
    # Targets resampled into an RoI by bilinear roi_align can overshoot [0, 1] by rounding
    # (1 + 1e-7): xlogy(1 - p, 1 - p) of a negative is NaN. Seen on real training batches.
    p = p_target.to(x.dtype).clamp(0.0, 1.0)
    bce = F.binary_cross_entropy_with_logits(x, p, reduction="none")
    neg_entropy = torch.xlogy(p, p) + torch.xlogy(1.0 - p, 1.0 - p)
    return bce + neg_entropy


def project_targets_on_boxes(
    targets_per_instance: torch.Tensor,
    boxes_xyxy_px: torch.Tensor,
    matched_idxs: torch.Tensor,
    resolution: int,
) -> torch.Tensor:
    """Crop and resample per-instance target maps into each RoI: FloatTensor[R, M, M].

    targets_per_instance: [N, H, W] (binary masks or P_S in [0, 1]) in image pixels;
    boxes_xyxy_px: [R, 4] RoIs; matched_idxs: [R] index of each RoI's instance. This is
    torchvision's ``project_masks_on_boxes`` (roi_align, bilinear, spatial scale 1, aligned=False
    as there) applied to float maps, so a P_S target is sampled exactly like a binary mask.
    """
    if boxes_xyxy_px.shape[0] == 0:
        return targets_per_instance.new_zeros((0, resolution, resolution), dtype=torch.float32)
    rois = torch.cat([matched_idxs.to(boxes_xyxy_px)[:, None], boxes_xyxy_px], dim=1)
    maps = targets_per_instance[:, None].to(rois)
    return roi_align(maps, rois, (resolution, resolution), 1.0)[:, 0]


def _gather_targets(
    mask_logits: torch.Tensor,
    proposals: list[torch.Tensor],
    gt_maps: list[torch.Tensor],
    gt_labels: list[torch.Tensor],
    matched_idxs: list[torch.Tensor],
) -> tuple[torch.Tensor, torch.Tensor]:
    m = mask_logits.shape[-1]
    labels = [lab[idx] for lab, idx in zip(gt_labels, matched_idxs, strict=True)]
    targets = [
        project_targets_on_boxes(g, p, i, m) for g, p, i in zip(gt_maps, proposals, matched_idxs, strict=True)
    ]
    if not targets:
        empty = mask_logits.new_zeros((0, m, m))
        return empty, empty
    lab = torch.cat(labels, dim=0)
    tgt = torch.cat(targets, dim=0)
    logits = mask_logits[torch.arange(lab.shape[0], device=lab.device), lab]
    return logits, tgt


def kl_mask_loss(
    mask_logits: torch.Tensor,
    proposals: list[torch.Tensor],
    gt_maps: list[torch.Tensor],
    gt_labels: list[torch.Tensor],
    matched_idxs: list[torch.Tensor],
) -> torch.Tensor:
    """Eq. (6): mean Bernoulli KL between RoI-aligned P_S and the mask head, scalar.

    mask_logits: FloatTensor[R, C, M, M] for the R positive RoIs of the images that carry mask
    targets; proposals / matched_idxs: per image, [R_i, 4] boxes and [R_i] instance indices;
    gt_maps: per image, FloatTensor[N_i, H, W] in [0, 1] (P_S or a binary mask);
    gt_labels: per image, [N_i] class ids. Returns ``mask_logits.sum() * 0`` when R = 0.
    """
    logits, tgt = _gather_targets(mask_logits, proposals, gt_maps, gt_labels, matched_idxs)
    if tgt.numel() == 0:
        return mask_logits.sum() * 0
    return bernoulli_kl_with_logits(logits, tgt).mean()


def ce_mask_loss(
    mask_logits: torch.Tensor,
    proposals: list[torch.Tensor],
    gt_maps: list[torch.Tensor],
    gt_labels: list[torch.Tensor],
    matched_idxs: list[torch.Tensor],
) -> torch.Tensor:
    """Eq. (5): torchvision's per-pixel binary cross entropy against binary masks, scalar.

    Same arguments as :func:`kl_mask_loss`; gt_maps must be binary masks (mask-level images).
    """
    logits, tgt = _gather_targets(mask_logits, proposals, gt_maps, gt_labels, matched_idxs)
    if tgt.numel() == 0:
        return mask_logits.sum() * 0
    return F.binary_cross_entropy_with_logits(logits.float(), tgt)
