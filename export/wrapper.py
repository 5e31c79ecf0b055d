"""The graph that leaves training: a trained detector minus everything the edge does itself.

:class:`EdgeExportModule` takes the contract's input (edge/model_contract.py: ``image`` float32
[1, 3, H, W], RGB in [0, 1], already resized to H×W) and runs, in eval mode, exactly what the
trained model's own inference runs, minus three things:

- no resize: torchvision's ``GeneralizedRCNNTransform`` resize is skipped (the legacy exporter
  traces it into a Resize that turns 427×640 into 426×639, DESIGN.md); the model was trained on
  images of this fixed size, so the resize was the identity anyway;
- no mask paste: ``mask_probs`` leave per RoI, FloatTensor[N, 1, M, M] (the sigmoid of the mask
  logits of the predicted class, eq. (6)'s P_o before pasting); edge/inference.py pastes them;
- with the centre head (train/model/centre_head.py), a fifth output ``centres`` FloatTensor[N, 2]
  (u, v input px): each box's plant centre;
- with the centre map (train/model/centre_map.py), an output ``centre_map`` FloatTensor[1, h, w]
  (the whole image's plant-centre probabilities, stride 8), after the per-detection ones;
- no mask-IoU suppression (train/model/suppression.py): it is data dependent; box NMS stays in
  the graph (NonMaxSuppression) and the mask-aware step is left to the edge, named in the
  metadata key ``nutsedge.postprocess``.

Normalisation (ImageNet mean/std) and the zero padding to a multiple of the transform's
``size_divisible`` happen inside, as in training, so the features equal the trained model's.
"""

from __future__ import annotations

import copy
import math
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn
from torchvision.models.detection.image_list import ImageList


class WrapError(ValueError):
    """The model cannot be wrapped for export (wrong type or configuration)."""


def _unfreeze_norms(module: nn.Module) -> None:
    """Each FrozenBatchNorm2d (``[model] norm = "frozen"``) as the eval-mode BatchNorm2d it equals,
    in place: the exporter folds a BatchNorm2d into the convolution before it, a FrozenBatchNorm2d
    it would leave as a Mul and an Add per layer."""
    from torchvision.ops import FrozenBatchNorm2d

    for name, child in list(module.named_children()):
        if isinstance(child, FrozenBatchNorm2d):
            bn = nn.BatchNorm2d(child.weight.numel(), eps=child.eps).eval()
            with torch.no_grad():
                bn.weight.copy_(child.weight)
                bn.bias.copy_(child.bias)
                bn.running_mean = child.running_mean.clone()
                bn.running_var = child.running_var.clone()
            setattr(module, name, bn)
        else:
            _unfreeze_norms(child)


class EdgeExportModule(nn.Module):
    """``module(image) -> (boxes, scores, labels[, mask_probs[, centres]][, centre_map])`` for a torchvision-style detector.

    image: FloatTensor[1, 3, H, W] RGB in [0, 1], H×W = ``input_hw``.
    Returns boxes FloatTensor[N, 4] (x0 y0 x1 y1, input px), scores FloatTensor[N],
    labels LongTensor[N] and, for a Mask R-CNN, mask_probs FloatTensor[N, 1, M, M]; with the
    centre head also centres FloatTensor[N, 2] (u, v input px).
    """

    mean: torch.Tensor
    std: torch.Tensor

    def __init__(self, *, model: Any, input_hw: tuple[int, int]) -> None:
        super().__init__()
        for part in ("backbone", "rpn", "roi_heads", "transform"):
            if not hasattr(model, part):
                raise WrapError(
                    f"cannot export {type(model).__name__}: it has no {part!r}; expected a torchvision "
                    "Mask R-CNN / Faster R-CNN as train.model.builders.build_model makes"
                )
        inner = copy.deepcopy(model).eval()
        _unfreeze_norms(inner)
        if hasattr(inner.roi_heads, "mask_nms_thresh"):
            inner.roi_heads.mask_nms_thresh = None  # data dependent: left to the edge
        self.backbone = inner.backbone
        self.rpn = inner.rpn
        self.roi_heads = inner.roi_heads
        self.has_mask = bool(inner.roi_heads.has_mask())
        self.has_centres = self.has_mask and getattr(inner.roi_heads, "centre_predictor", None) is not None
        self.has_centre_map = getattr(inner.roi_heads, "centre_map_head", None) is not None
        self.input_hw = (int(input_hw[0]), int(input_hw[1]))
        mean = torch.tensor(inner.transform.image_mean, dtype=torch.float32).view(1, 3, 1, 1)
        std = torch.tensor(inner.transform.image_std, dtype=torch.float32).view(1, 3, 1, 1)
        self.register_buffer("mean", mean)
        self.register_buffer("std", std)
        div = int(inner.transform.size_divisible)
        h, w = self.input_hw
        self.pad_bottom_px = int(math.ceil(h / div) * div) - h
        self.pad_right_px = int(math.ceil(w / div) * div) - w

    @property
    def output_names(self) -> tuple[str, ...]:
        return tuple(name for name, _ in self._outputs)

    @property
    def _outputs(self) -> tuple[tuple[str, str], ...]:
        """(graph output name, key of the detection dict) in the contract's order."""
        outs = [("boxes", "boxes"), ("scores", "scores"), ("labels", "labels")]
        if self.has_mask:
            outs.append(("mask_probs", "masks"))
        if self.has_centres:
            outs.append(("centres", "centres"))
        if self.has_centre_map:
            outs.append(("centre_map", "centre_map"))
        return tuple(outs)

    def forward(self, image: torch.Tensor) -> tuple[torch.Tensor, ...]:
        x = (image - self.mean) / self.std
        if self.pad_bottom_px or self.pad_right_px:
            x = F.pad(x, (0, self.pad_right_px, 0, self.pad_bottom_px), value=0.0)
        features = self.backbone(x)
        images = ImageList(x, [self.input_hw])
        proposals, _ = self.rpn(images, features)
        detections, _ = self.roi_heads(features, proposals, [self.input_hw])
        d = detections[0]
        return tuple(d[key] for _, key in self._outputs)
