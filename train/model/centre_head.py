"""The plant-centre head (issue 16): a keypoint-style output beside the mask branch.

The skeleton decoder (edge/skeleton) finds a plant's centre where its decoded leaves meet,
which is only as good as the 28 × 28 skeleton map; on unfamiliar scenes a leaf missed or two
fused skews it (centre error p95 ~55 px on the own test set, where the oracle's maps give a
few px). This head predicts the centre directly: on the mask head's RoI features, a 2×
transposed convolution and a 1 × 1 convolution give M × M logits, trained with the cross
entropy of their spatial softmax against a bilinear soft target at the true centre (Mask
R-CNN's keypoint head, He et al. 2017, with one keypoint and a soft target); its mean is the
centre. It leaves the mask branch and its KL loss (eq. (6)) as they are.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn


class CentrePredictor(nn.Module):
    """RoI features [R, C, M/2, M/2] -> centre logits [R, M, M]."""

    def __init__(self, in_channels: int, mid_channels: int) -> None:
        super().__init__()
        self.up = nn.ConvTranspose2d(in_channels, mid_channels, 2, stride=2)
        self.logits = nn.Conv2d(mid_channels, 1, 1)
        nn.init.kaiming_normal_(self.up.weight, mode="fan_out", nonlinearity="relu")
        assert self.up.bias is not None and self.logits.bias is not None
        nn.init.zeros_(self.up.bias)
        # Zero logits: a uniform softmax at the start, so the new head's first loss is log(M²)
        # (6.7 nats at M = 28) and its first gradients do not swamp the trained mask head's.
        nn.init.zeros_(self.logits.weight)
        nn.init.zeros_(self.logits.bias)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.logits(F.relu(self.up(x)))[:, 0]


def centre_cells_on_boxes(
    centres_px: torch.Tensor, boxes_xyxy_px: torch.Tensor, matched_idxs: torch.Tensor, resolution: int
) -> torch.Tensor:
    """Each RoI's plant centre in its M × M cell grid: FloatTensor[R, 2] (u, v in cells, cell i
    spans [i, i + 1)); NaN where the instance has no centre or the centre lies outside the RoI.

    centres_px: [N, 2] per instance (u, v image px; NaN = unknown); boxes_xyxy_px: [R, 4];
    matched_idxs: [R] instance of each RoI.
    """
    # float32 throughout: under bf16 autocast the proposals are bf16, and a centre cast to them
    # would be rounded to 2-4 px on a 576 px input (up to a cell of a small box).
    c = centres_px[matched_idxs.to(centres_px.device)].float()
    b = boxes_xyxy_px.float()
    wh = (b[:, 2:] - b[:, :2]).clamp(min=1e-6)
    cells = (c - b[:, :2]) / wh * resolution
    inside = ((cells >= 0) & (cells < resolution)).all(dim=1)
    return torch.where(inside[:, None], cells, torch.full_like(cells, float("nan")))


def bilinear_cell_target(cells: torch.Tensor, resolution: int) -> torch.Tensor:
    """Distributions over the M × M grid whose mean is each point: FloatTensor[R, M, M].

    A point at (u, v) cells (cell centres at i + 0.5) puts weight on its four nearest cell
    centres, bilinearly, so Σ p · (i + 0.5) = u exactly away from the grid's border (there the
    border cell takes all). cells: [R, 2], finite.
    """
    m = resolution
    p = (cells - 0.5).clamp(0.0, m - 1.0)
    i0 = p.floor().clamp(max=m - 2).long()  # M >= 4 (ModelConfig.mask_resolution)
    f = p - i0.to(p)
    r = torch.arange(cells.shape[0], device=cells.device)
    out = cells.new_zeros((cells.shape[0], m, m))
    for dv, wv in ((0, 1 - f[:, 1]), (1, f[:, 1])):
        for du, wu in ((0, 1 - f[:, 0]), (1, f[:, 0])):
            out.index_put_((r, i0[:, 1] + dv, i0[:, 0] + du), wv * wu, accumulate=True)
    return out


def centre_loss(
    centre_logits: torch.Tensor,
    proposals: list[torch.Tensor],
    gt_centres: list[torch.Tensor],
    matched_idxs: list[torch.Tensor],
) -> torch.Tensor:
    """Cross entropy of the spatial softmax over each RoI's M × M centre logits against
    :func:`bilinear_cell_target` of its plant's centre (the keypoint loss of Mask R-CNN with a
    soft target, so the predicted distribution's mean is an unbiased centre), scalar.

    centre_logits: [R, M, M] for the positive RoIs, in the order of ``proposals``;
    gt_centres: per image, [N_i, 2] (NaN = no centre known). RoIs whose centre is unknown or
    outside the RoI do not count; ``centre_logits.sum() * 0`` when none is left.
    """
    m = centre_logits.shape[-1]
    if not proposals:
        return centre_logits.sum() * 0
    cells = torch.cat(
        [
            centre_cells_on_boxes(c, p, i, m)
            for c, p, i in zip(gt_centres, proposals, matched_idxs, strict=True)
        ]
    )
    valid = torch.isfinite(cells).all(dim=1)
    if not bool(valid.any()):
        return centre_logits.sum() * 0
    target = bilinear_cell_target(cells[valid], m).flatten(1)
    logp = F.log_softmax(centre_logits[valid].float().flatten(1), dim=1)
    return -(target * logp).sum(dim=1).mean()


def centres_from_logits(centre_logits: torch.Tensor, boxes_xyxy_px: torch.Tensor) -> torch.Tensor:
    """The mean of each RoI's spatial softmax, in image px: FloatTensor[R, 2] (u, v).

    centre_logits: [R, M, M]; boxes_xyxy_px: [R, 4], the boxes the logits were computed on.
    The mean (not the arg-max) is what :func:`centre_loss` makes unbiased, and it is two
    reductions, so it exports to ONNX as it is.
    """
    m = centre_logits.shape[-1]
    # flatten, not reshape(R, M²): ONNX's Reshape cannot infer -1 when R = 0 (a frame with no box).
    prob = F.softmax(torch.flatten(centre_logits.float(), 1), dim=1).reshape(-1, m, m)
    grid = (torch.arange(m, device=prob.device, dtype=prob.dtype) + 0.5) / m
    u = (prob.sum(dim=1) * grid).sum(dim=1)
    v = (prob.sum(dim=2) * grid).sum(dim=1)
    wh = boxes_xyxy_px[:, 2:] - boxes_xyxy_px[:, :2]
    return boxes_xyxy_px[:, :2] + torch.stack([u, v], dim=1) * wh
