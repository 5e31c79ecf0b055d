"""The mask predictor's stride-4 path (``model.mask_fine``): finer leaves for the KL mask.

The mask head reads the stride-8 ``detail`` map at M/2 × M/2 and its predictor upsamples ×2 to
the M × M map P_o that eq. (6) compares with the NSPM P_S (M = 28). A nutsedge leaf is 7-13 px wide
at 1200 × 800 and the NSPM's band at t = 0.5 (eq. (8)) about 2.4 σ ≈ 28 px: a stride-8 cell of the
576 × 384 input is 17 frame px, so the predictor guesses where in its cell a leaf runs, and r_IoU
pays for every guess. This path samples the backbone's raw stride-4 block (24 channels,
:data:`train.model.backbones.FINE`) at M × M for each RoI, a depthwise 3 × 3 and a pointwise
projection to the predictor's width, and adds it to the predictor's upsampled features before
its last 1 × 1 convolution:

    logits = W_logits · relu(relu(deconv(x)) + pw(relu(dw(RoIAlign_M(fine)))))

The projection starts at zero, so a model with the path starts as the model without it (a
checkpoint or ONNX file without these weights gives the same masks) and learns what the finer
map adds. It costs one RoIAlign of 24 channels and two small convolutions per detection; the
box, RPN, centre head and centre map never see it.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn
from torchvision.ops import MultiScaleRoIAlign

from train.model.backbones import FINE


class MaskFine(nn.Module):
    """Per-RoI stride-4 features for the mask predictor (module docstring)."""

    def __init__(self, in_channels: int, out_channels: int, resolution: int) -> None:
        super().__init__()
        self.pool = MultiScaleRoIAlign(featmap_names=[FINE], output_size=resolution, sampling_ratio=2)
        self.dw = nn.Conv2d(in_channels, in_channels, 3, padding=1, groups=in_channels)
        self.pw = nn.Conv2d(in_channels, out_channels, 1)
        assert self.pw.bias is not None
        nn.init.zeros_(self.pw.weight)
        nn.init.zeros_(self.pw.bias)

    def forward(
        self,
        features: dict[str, torch.Tensor],
        proposals: list[torch.Tensor],
        image_shapes: list[tuple[int, int]],
    ) -> torch.Tensor:
        """[R, out_channels, M, M] for the R boxes of ``proposals`` (input px)."""
        x = self.pool({FINE: features[FINE]}, proposals, image_shapes)
        out: torch.Tensor = self.pw(F.relu(self.dw(x)))
        return out


def fine_mask_logits(predictor: nn.Module, mask_features: torch.Tensor, fine: torch.Tensor) -> torch.Tensor:
    """torchvision's MaskRCNNPredictor (conv5_mask, relu5_mask, mask_fcn_logits) with the fine
    path added before its last convolution (module docstring)."""
    up = F.relu(predictor.get_submodule("conv5_mask")(mask_features))
    logits: torch.Tensor = predictor.get_submodule("mask_fcn_logits")(F.relu(up + fine))
    return logits
