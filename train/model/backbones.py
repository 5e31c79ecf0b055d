"""Backbones with FPN, built from scratch (weights=None, never downloaded).

Trainable batch norm or GroupNorm everywhere: torchvision's default FrozenBatchNorm2d with random
weights is a fixed affine map (mean 0, var 1), i.e. no normalisation at all (DESIGN.md).
The feature levels are counted from a real forward pass, so the anchor generator and the RoI
poolers always match what the backbone gives (ResNet-FPN: 4 maps + pool = 5 levels;
MobileNetV3-FPN here: strides 16, 32, 32 + pool = 4 levels). ``efficientnet_lite0_fpn_s16_d8``
adds a stride-8 ``detail`` map that only the mask (and centre) head reads (:class:`BodyWithFPNAndDetail`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn
from torchvision.models import mobilenet_v3_large, resnet18, resnet50, resnet101
from torchvision.models.detection.backbone_utils import BackboneWithFPN
from torchvision.ops import FrozenBatchNorm2d
from torchvision.ops.feature_pyramid_network import FeaturePyramidNetwork, LastLevelMaxPool

from train.model.config import BACKBONES, LITE0_BACKBONES, ConfigError
from train.model.efficientnet_lite import (
    BN_EPS,
    BN_MOMENTUM,
    FPN_BLOCKS,
    FPN_BLOCKS_S16,
    EfficientNetLite0,
    Lite0Body,
)


@dataclass(frozen=True, kw_only=True)
class BuiltBackbone:
    """A backbone and what the heads need to know about it."""

    module: nn.Module
    """Image batch -> OrderedDict of FPN maps; has ``out_channels`` (what torchvision's heads read)."""
    level_names: tuple[str, ...]
    """The levels the RPN reads (anchors need one size tuple per level): every output but ``detail``."""
    roi_level_names: tuple[str, ...]
    """The levels the box head's RoI pooler reads (the RPN's but the extra max-pool level)."""
    strides_px: tuple[int, ...]
    """Of ``level_names``."""
    mask_level_names: tuple[str, ...] = ()
    """The levels the mask head's RoI pooler reads; () = ``roi_level_names``."""


class BodyWithFPN(nn.Module):
    """A body returning a dict of maps (finest first) and an FPN over them, as torchvision's
    BackboneWithFPN but for bodies whose blocks are not direct children (EfficientNet-Lite0)."""

    def __init__(
        self,
        body: nn.Module,
        in_channels: list[int],
        out_channels: int,
        norm_layer: Callable[[int], nn.Module] | None,
    ) -> None:
        super().__init__()
        self.body = body
        self.fpn = FeaturePyramidNetwork(
            in_channels, out_channels, extra_blocks=LastLevelMaxPool(), norm_layer=norm_layer
        )
        self.out_channels = out_channels

    def forward(self, x: torch.Tensor) -> dict[str, torch.Tensor]:
        out: dict[str, torch.Tensor] = self.fpn(self.body(x))
        return out


DETAIL = "detail"
"""The output key of the stride-8 map that only the mask head reads."""


class BodyWithFPNAndDetail(BodyWithFPN):
    """``efficientnet_lite0_fpn_s16``'s FPN (strides 16 / 32 + pool, the same keys and weights)
    and a stride-8 ``detail`` map for the mask and centre heads only: P4 upsampled ×2 plus a
    depthwise 3 × 3 and a pointwise projection of the stride-8 block (40 channels).

    The projection starts at zero, so a model started from an s16 checkpoint starts as that
    model (its mask head reads P4, bilinearly resampled) and learns what the finer map adds:
    crowded plants share stride-16 cells, the leaves of two touching plants do not share
    stride-8 ones. The RPN and the box head never see it, so it costs a 3 × 3 depthwise and a
    1 × 1 convolution at stride 8, not an FPN level with anchors (the stride-8 level of
    ``efficientnet_lite0_fpn`` cost 1.67× the v1 model's latency)."""

    def __init__(
        self,
        body: nn.Module,
        in_channels: list[int],
        out_channels: int,
        norm_layer: Callable[[int], nn.Module] | None,
    ) -> None:
        if len(in_channels) != 3:
            raise ValueError(
                f"BodyWithFPNAndDetail needs 3 body maps (strides 8, 16, 32), got {len(in_channels)}"
            )
        super().__init__(body, in_channels[1:], out_channels, norm_layer)
        fine = in_channels[0]
        self.detail_dw = nn.Conv2d(fine, fine, 3, padding=1, groups=fine)
        self.detail_pw = nn.Conv2d(fine, out_channels, 1)
        assert self.detail_pw.bias is not None
        nn.init.zeros_(self.detail_pw.weight)
        nn.init.zeros_(self.detail_pw.bias)

    def forward(self, x: torch.Tensor) -> dict[str, torch.Tensor]:
        maps = self.body(x)
        fine = maps["0"]
        out: dict[str, torch.Tensor] = self.fpn({"0": maps["1"], "1": maps["2"]})
        p4 = F.interpolate(out["0"], size=fine.shape[-2:], mode="bilinear", align_corners=False)
        out[DETAIL] = p4 + self.detail_pw(F.relu(self.detail_dw(fine)))
        return out


def norm_factory(norm: str, *, eps: float = 1e-5, momentum: float = 0.1) -> Callable[[int], nn.Module]:
    """``"batch"`` → trainable BatchNorm2d (``eps``, ``momentum``); ``"group"`` → GroupNorm with
    up to 32 groups dividing C; ``"frozen"`` → torchvision's FrozenBatchNorm2d (``eps``): the same
    state_dict keys as BatchNorm2d (no ``num_batches_tracked``), statistics and affine fixed."""
    if norm == "frozen":

        def frozen_norm(channels: int) -> nn.Module:
            return FrozenBatchNorm2d(channels, eps=eps)

        return frozen_norm
    if norm == "batch":

        def batch_norm(channels: int) -> nn.Module:
            return nn.BatchNorm2d(channels, eps=eps, momentum=momentum)

        return batch_norm
    if norm == "group":

        def group_norm(channels: int) -> nn.Module:
            return nn.GroupNorm(math.gcd(32, channels), channels)

        return group_norm
    raise ConfigError(f"model.norm: must be 'batch', 'group' or 'frozen', got {norm!r}")


def build_backbone(*, name: str, norm: str, fpn_channels: int) -> BuiltBackbone:
    """Build ``name`` (one of :data:`BACKBONES`) with random weights and an FPN of ``fpn_channels``."""
    norm_layer = norm_factory(norm)
    fpn_norm = norm_layer if norm == "group" else None
    if name.startswith("resnet"):
        ctor = {"resnet18_fpn": resnet18, "resnet50_fpn": resnet50, "resnet101_fpn": resnet101}[name]
        body = ctor(weights=None, norm_layer=norm_layer)
        stage2 = body.inplanes // 8
        return_layers = {f"layer{k}": str(v) for v, k in enumerate((1, 2, 3, 4))}
        in_channels = [stage2 * 2 ** (k - 1) for k in (1, 2, 3, 4)]
        module = BackboneWithFPN(
            body,
            return_layers,
            in_channels,
            fpn_channels,
            extra_blocks=LastLevelMaxPool(),
            norm_layer=fpn_norm,
        )
    elif name == "mobilenet_v3_large_fpn":
        features = mobilenet_v3_large(weights=None, norm_layer=norm_layer).features
        stage_indices = (
            [0] + [i for i, b in enumerate(features) if getattr(b, "_is_cn", False)] + [len(features) - 1]
        )
        num_stages = len(stage_indices)
        # torchvision returns the last two stages, which are both stride 32 (20×14 cells at
        # 640×427, coarse for 50 px plants); we add the stride-16 stage in front.
        returned = (num_stages - 3, num_stages - 2, num_stages - 1)
        return_layers = {f"{stage_indices[k]}": str(v) for v, k in enumerate(returned)}
        in_channels = [features[stage_indices[i]].out_channels for i in returned]
        module = BackboneWithFPN(
            features,
            return_layers,
            in_channels,
            fpn_channels,
            extra_blocks=LastLevelMaxPool(),
            norm_layer=fpn_norm,
        )
    elif name in LITE0_BACKBONES:
        blocks = FPN_BLOCKS_S16 if name == "efficientnet_lite0_fpn_s16" else FPN_BLOCKS
        # Lite0's own BN constants, so that its ImageNet statistics mean what they meant.
        body = Lite0Body(norm=norm_factory(norm, eps=BN_EPS, momentum=BN_MOMENTUM), return_blocks=blocks)
        in_channels = [EfficientNetLite0.block_channels(b) for b in blocks]
        if name == "efficientnet_lite0_fpn_s16_d8":
            module = BodyWithFPNAndDetail(body, in_channels, fpn_channels, fpn_norm)
        else:
            module = BodyWithFPN(body, in_channels, fpn_channels, fpn_norm)
    else:
        raise ConfigError(f"model.backbone: must be one of {BACKBONES}, got {name!r}")
    names, strides = _probe_levels(module)
    rpn_levels = [(n, s) for n, s in zip(names, strides, strict=True) if n != DETAIL]
    return BuiltBackbone(
        module=module,
        level_names=tuple(n for n, _ in rpn_levels),
        roi_level_names=tuple(n for n, _ in rpn_levels if n != "pool"),
        strides_px=tuple(s for _, s in rpn_levels),
        mask_level_names=(DETAIL,) if DETAIL in names else (),
    )


def _probe_levels(module: nn.Module, size_px: int = 256) -> tuple[tuple[str, ...], tuple[int, ...]]:
    was_training = module.training
    module.eval()
    with torch.no_grad():
        out = module(torch.zeros(1, 3, size_px, size_px))
    module.train(was_training)
    names = tuple(out.keys())
    strides = tuple(size_px // int(v.shape[-1]) for v in out.values())
    return names, strides


def default_anchor_sizes_px(strides_px: tuple[int, ...]) -> tuple[tuple[int, ...], ...]:
    """One size tuple per level, finest first, the same count on every level (torchvision's
    RPNHead predicts a fixed number of anchors per location). 5 levels: torchvision's 32..512,
    one per level. Fewer: ceil(5 / n) sizes per level, geometric from 32 to 512 px, so plants of
    every size still get an anchor (4 levels: (32, 48), (71, 105), (156, 232), (345, 512))."""
    n = len(strides_px)
    if n >= 5:
        return tuple((32 * 2**i,) for i in range(n))
    per = math.ceil(5 / n)
    count = n * per
    sizes = [round(32 * 16 ** (j / (count - 1))) for j in range(count)]
    return tuple(tuple(sizes[i * per : (i + 1) * per]) for i in range(n))
