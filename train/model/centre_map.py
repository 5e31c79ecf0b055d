"""The plant-centre map (issue 16): one heat map over the whole image whose peaks are plant centres.

Why: Mask R-CNN gives two crowded plants overlapping masks, and mask-IoU duplicate removal
(train/model/suppression.py) then drops the second plant; after the fact, true neighbours and
duplicates of one plant look alike in every per-detection feature (session 16). A map that
counts plants bottom-up tells them apart: two detections whose boxes hold two distinct peaks
are two plants. It is CenterNet's keypoint heat map (Zhou et al. 2019, "Objects as Points"):
on the stride-8 ``detail`` map (train/model/backbones.py), three convolutions give one logit a
cell; the target is a Gaussian at each plant centre whose peak cell is 1, and the loss is
CenterNet's penalty-reduced focal loss. It reads the features only: the boxes, masks and
centres of the detector are unchanged, so it can be trained alone on a trained detector's
frozen features (``train_parts = ["centre_map"]``). At inference its peaks can also seed the
box head with proposals (:func:`seed_proposals`, ``model.centre_map_seeds``).
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

PRIOR_PROBABILITY = 0.1
"""Initial sigmoid of every cell (CenterNet's -2.19 bias): the loss starts small and stable."""

SIGMA_PER_BOX_SIDE = 0.06
"""σ of a centre's Gaussian as a share of its box's geometric-mean side (cells = px / stride)."""

MIN_SIGMA_CELLS = 0.8

STRIDE_PX = 8
"""The map's cell in input px: the ``detail`` level's stride (train/model/backbones.py)."""


class CentreMapHead(nn.Module):
    """Features [B, C, h, w] (stride ``stride_px``) -> centre logits [B, h, w]."""

    def __init__(self, in_channels: int, mid_channels: int = 64, *, stride_px: int = STRIDE_PX) -> None:
        super().__init__()
        self.stride_px = stride_px
        self.conv1 = nn.Conv2d(in_channels, mid_channels, 3, padding=1)
        self.conv2 = nn.Conv2d(mid_channels, mid_channels, 3, padding=1)
        self.logits = nn.Conv2d(mid_channels, 1, 1)
        assert self.logits.bias is not None
        nn.init.constant_(self.logits.bias, -math.log((1 - PRIOR_PROBABILITY) / PRIOR_PROBABILITY))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.logits(F.relu(self.conv2(F.relu(self.conv1(x)))))[:, 0]


def seed_proposals(
    probs: torch.Tensor,
    image_shapes: list[tuple[int, int]],
    *,
    stride_px: int,
    count: int,
    threshold: float,
    sides_px: tuple[int, ...],
) -> list[torch.Tensor]:
    """Proposals grown from the map's peaks: a list (one per image) of FloatTensor[M, 4] xyxy
    input px.

    probs: [B, h, w] map probabilities. A peak is a cell at least ``threshold`` and no lower than
    its 8 neighbours; the ``count`` strongest of them each give one square of each side in
    ``sides_px`` centred on the cell's centre, clipped to the image. The box head scores and
    refines them like the RPN's own proposals, so a plant the RPN gave no good box (small,
    occluded, under a neighbour's box) still reaches the box and mask heads. Every cell of a
    plateau is a peak here (the edge's :func:`edge.centre_map.centre_map_peaks` makes one of it):
    extra proposals on one plant, which box NMS merges. Squares that clipping leaves empty (a
    peak in a smaller image's padding, in a batch of unequal sizes) are dropped.
    """
    pooled = F.max_pool2d(probs[:, None], 3, stride=1, padding=1)[:, 0]
    peak = torch.where((probs >= pooled) & (probs >= threshold), probs, torch.zeros_like(probs))
    flat = peak.flatten(1)
    k = min(count, int(flat.shape[1]))
    score, idx = flat.topk(k, dim=1)
    w = probs.shape[2]
    u = (idx % w).float() * stride_px + stride_px / 2
    v = torch.div(idx, w, rounding_mode="floor").float() * stride_px + stride_px / 2
    out: list[torch.Tensor] = []
    for i, (img_h, img_w) in enumerate(image_shapes):
        keep = score[i] > 0
        ui, vi = u[i][keep], v[i][keep]
        boxes = torch.cat(
            [torch.stack([ui - s / 2, vi - s / 2, ui + s / 2, vi + s / 2], dim=1) for s in sides_px]
        )
        boxes[:, 0::2] = boxes[:, 0::2].clamp(0, img_w)
        boxes[:, 1::2] = boxes[:, 1::2].clamp(0, img_h)
        out.append(boxes[(boxes[:, 2] > boxes[:, 0]) & (boxes[:, 3] > boxes[:, 1])])
    return out


def centre_map_target(
    centres_px: torch.Tensor, boxes_xyxy_px: torch.Tensor, map_hw: tuple[int, int], stride_px: int
) -> torch.Tensor:
    """The heat-map target of one image: FloatTensor[h, w] in [0, 1].

    centres_px: [N, 2] (u, v input px; NaN rows = centre unknown, left out); boxes_xyxy_px:
    [N, 4] (for σ). Cell (i, j) covers input px [j·s, (j+1)·s) × [i·s, (i+1)·s); each centre
    gives exp(-d²/2σ²) around it (d in cells from the centre, σ = max(0.8, 0.06 · √(w·h) / s))
    and exactly 1 at the cell that holds it; overlapping plants take the maximum.
    """
    h, w = map_hw
    out = torch.zeros((h, w), dtype=torch.float32, device=centres_px.device)
    c = centres_px.float()
    b = boxes_xyxy_px.float()
    ok = torch.isfinite(c).all(dim=1)
    if not bool(ok.any()):
        return out
    c, b = c[ok], b[ok]
    side = ((b[:, 2] - b[:, 0]).clamp(min=1.0) * (b[:, 3] - b[:, 1]).clamp(min=1.0)).sqrt()
    sigma = (SIGMA_PER_BOX_SIDE * side / stride_px).clamp(min=MIN_SIGMA_CELLS)
    cu = c[:, 0] / stride_px - 0.5  # in cell-centre coordinates
    cv = c[:, 1] / stride_px - 0.5
    ys = torch.arange(h, dtype=torch.float32, device=out.device)
    xs = torch.arange(w, dtype=torch.float32, device=out.device)
    d2 = (xs[None, None, :] - cu[:, None, None]) ** 2 + (ys[None, :, None] - cv[:, None, None]) ** 2
    out = torch.exp(-d2 / (2 * sigma[:, None, None] ** 2)).amax(dim=0)
    iu = torch.floor(c[:, 0] / stride_px).long()
    iv = torch.floor(c[:, 1] / stride_px).long()
    inside = (iu >= 0) & (iu < w) & (iv >= 0) & (iv < h)
    out[iv[inside], iu[inside]] = 1.0
    return out


def centre_map_loss(logits: torch.Tensor, targets: torch.Tensor) -> torch.Tensor:
    """CenterNet's penalty-reduced focal loss (α = 2, β = 4), summed over cells and divided by
    the number of centres (at least 1), scalar. logits, targets: [B, h, w]; targets from
    :func:`centre_map_target` (1 at a centre's cell)."""
    x = logits.float()
    t = targets.float()
    pos = t.eq(1.0).float()
    logp = F.logsigmoid(x)
    log1mp = F.logsigmoid(-x)
    p = torch.sigmoid(x)
    pos_loss = -(logp * (1 - p) ** 2 * pos).sum()
    neg_loss = -(log1mp * p**2 * (1 - t) ** 4 * (1 - pos)).sum()
    return (pos_loss + neg_loss) / pos.sum().clamp(min=1.0)
