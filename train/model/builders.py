"""Builders for the paper's detectors (section IV, Algs. a-d) on any configured backbone.

- :func:`build_mask_rcnn_kl`: Mask R-CNN, mask loss = Bernoulli KL against P_S, eq. (6) (Algs. c, d).
- :func:`build_mask_rcnn_ce`: Mask R-CNN, torchvision's per-pixel CE, eq. (5) (Alg. b).
- :func:`build_faster_rcnn`: Faster R-CNN, no mask branch (Alg. a).
- :func:`build_model`: whichever ``ModelConfig.architecture`` / ``mask_loss`` names.

Alg. d differs from c only in its data (D_sp ∪ D_r) and two-stage schedule, which the training
config expresses. All weights are random (weights=None, weights_backbone=None); initial weights
come from a local file through train/model/weights.py.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import torch
from torch import nn
from torchvision.models.detection import FasterRCNN, MaskRCNN
from torchvision.models.detection.anchor_utils import AnchorGenerator
from torchvision.models.detection.faster_rcnn import FastRCNNPredictor, TwoMLPHead
from torchvision.models.detection.mask_rcnn import MaskRCNNHeads, MaskRCNNPredictor
from torchvision.models.detection.rpn import RegionProposalNetwork, RPNHead
from torchvision.models.detection.transform import GeneralizedRCNNTransform
from torchvision.ops import MultiScaleRoIAlign

from train.model.backbones import DETAIL, build_backbone, default_anchor_sizes_px
from train.model.centre_head import CentrePredictor
from train.model.centre_map import CentreMapHead
from train.model.config import LITE0_BACKBONES, ConfigError, ModelConfig
from train.model.efficientnet_lite import LITE_MEAN, LITE_STD
from train.model.roi_heads import CENTRE_MAP_PREFIX, NutsedgeRoIHeads

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


class InputSizeError(ValueError):
    """An image reached the model at a size other than the configured input size."""


class FixedSizeTransform(GeneralizedRCNNTransform):  # torchvision is untyped (Any base)
    """Normalise and batch, never resize: images arrive at the configured size (the data loader
    and the edge resize outside the model, which is also what exports cleanly, DESIGN.md)."""

    def __init__(
        self,
        *,
        width_px: int,
        height_px: int,
        mean: tuple[float, float, float] = IMAGENET_MEAN,
        std: tuple[float, float, float] = IMAGENET_STD,
    ) -> None:
        super().__init__(
            min_size=min(width_px, height_px),
            max_size=max(width_px, height_px),
            image_mean=list(mean),
            image_std=list(std),
        )
        self.width_px = width_px
        self.height_px = height_px

    def resize(
        self, image: torch.Tensor, target: dict[str, torch.Tensor] | None = None
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor] | None]:
        h, w = image.shape[-2:]
        if (int(w), int(h)) != (self.width_px, self.height_px):
            raise InputSizeError(
                f"image is {int(w)}x{int(h)} px but the model was configured for "
                f"{self.width_px}x{self.height_px}; resize it first (train.training.data.letterbox)"
            )
        return image, target


def build_model(cfg: ModelConfig) -> MaskRCNN | FasterRCNN:
    """The detector ``cfg`` describes, random weights, in train mode."""
    bb = build_backbone(name=cfg.backbone, norm=cfg.norm, fpn_channels=cfg.fpn_channels)
    sizes = cfg.anchor_sizes_px or default_anchor_sizes_px(bb.strides_px)
    if len(sizes) != len(bb.level_names):
        raise ConfigError(
            f"model.anchor_sizes_px: {cfg.backbone} gives {len(bb.level_names)} feature levels "
            f"(strides {list(bb.strides_px)} px) but {len(sizes)} anchor size lists were given"
        )
    if len({len(lvl) for lvl in sizes}) != 1:
        raise ConfigError(
            f"model.anchor_sizes_px: every level needs the same number of sizes (the RPN head predicts a "
            f"fixed number of anchors per location), got {[list(lvl) for lvl in sizes]}"
        )
    anchors = AnchorGenerator(sizes=sizes, aspect_ratios=(cfg.anchor_aspect_ratios,) * len(sizes))
    c = cfg.fpn_channels
    rpn_head = RPNHead(c, anchors.num_anchors_per_location()[0])
    box_pool = MultiScaleRoIAlign(featmap_names=list(bb.roi_level_names), output_size=7, sampling_ratio=2)
    box_head = TwoMLPHead(c * 7 * 7, cfg.box_head_dim)
    box_predictor = FastRCNNPredictor(cfg.box_head_dim, cfg.num_classes)
    common: dict[str, Any] = dict(
        rpn_anchor_generator=anchors,
        rpn_head=rpn_head,
        rpn_pre_nms_top_n_train=cfg.rpn_pre_nms_top_n_train,
        rpn_post_nms_top_n_train=cfg.rpn_post_nms_top_n_train,
        rpn_pre_nms_top_n_test=cfg.rpn_pre_nms_top_n_test,
        rpn_post_nms_top_n_test=cfg.rpn_post_nms_top_n_test,
        rpn_batch_size_per_image=cfg.rpn_batch_size_per_image,
        box_roi_pool=box_pool,
        box_head=box_head,
        box_predictor=box_predictor,
        box_score_thresh=cfg.box_score_thresh,
        box_nms_thresh=cfg.box_nms_thresh,
        box_detections_per_img=cfg.detections_per_img,
        box_batch_size_per_image=cfg.box_batch_size_per_image,
    )
    model: MaskRCNN | FasterRCNN
    if cfg.has_mask:
        half = cfg.mask_resolution // 2
        mask_pool = MultiScaleRoIAlign(
            featmap_names=list(bb.mask_level_names or bb.roi_level_names), output_size=half, sampling_ratio=2
        )
        mask_head = MaskRCNNHeads(c, list(cfg.mask_head_channels), 1)
        mask_predictor = MaskRCNNPredictor(
            cfg.mask_head_channels[-1], cfg.mask_predictor_channels, cfg.num_classes
        )
        model = MaskRCNN(
            bb.module,
            num_classes=None,
            mask_roi_pool=mask_pool,
            mask_head=mask_head,
            mask_predictor=mask_predictor,
            **common,
        )
    else:
        model = FasterRCNN(bb.module, num_classes=None, **common)
    if bb.mask_level_names:
        model.rpn = RPNOnLevels(model.rpn, bb.level_names)
    mean, std = input_normalisation(cfg.backbone)
    model.transform = FixedSizeTransform(
        width_px=cfg.input_width_px, height_px=cfg.input_height_px, mean=mean, std=std
    )
    if cfg.centre_map and DETAIL not in bb.mask_level_names:
        raise ConfigError(
            f"model.centre_map: needs a backbone with the stride-8 detail map (e.g. "
            f"efficientnet_lite0_fpn_s16_d8), {cfg.backbone!r} has levels {list(bb.level_names)}"
        )
    model.roi_heads = _swap_roi_heads(model.roi_heads, cfg)
    return model


class RPNOnLevels(RegionProposalNetwork):
    """torchvision's RPN reading only the named feature levels: a backbone's ``detail`` map is
    the mask head's alone (no anchors, no RPN head pass over it). Same submodules and state_dict
    keys as the RPN it is built from."""

    def __init__(self, rpn: RegionProposalNetwork, levels: tuple[str, ...]) -> None:
        super().__init__(
            rpn.anchor_generator,
            rpn.head,
            rpn.proposal_matcher.high_threshold,
            rpn.proposal_matcher.low_threshold,
            rpn.fg_bg_sampler.batch_size_per_image,
            rpn.fg_bg_sampler.positive_fraction,
            dict(rpn._pre_nms_top_n),
            dict(rpn._post_nms_top_n),
            rpn.nms_thresh,
            rpn.score_thresh,
        )
        self.levels = levels

    def forward(
        self,
        images: Any,
        features: dict[str, torch.Tensor],
        targets: list[dict[str, torch.Tensor]] | None = None,
    ) -> tuple[list[torch.Tensor], dict[str, torch.Tensor]]:
        return super().forward(images, {k: features[k] for k in self.levels}, targets)


def input_normalisation(backbone: str) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """(mean, std) the backbone's pretrained weights expect of RGB in [0, 1]: Lite's [-1, 1]
    for EfficientNet-Lite0, ImageNet's statistics otherwise. Part of the graph (the export
    normalises inside the model), so the edge never needs to know."""
    if backbone in LITE0_BACKBONES:
        return LITE_MEAN, LITE_STD
    return IMAGENET_MEAN, IMAGENET_STD


def _swap_roi_heads(old: Any, cfg: ModelConfig) -> NutsedgeRoIHeads:
    heads = NutsedgeRoIHeads(
        old.box_roi_pool,
        old.box_head,
        old.box_predictor,
        old.proposal_matcher.high_threshold,
        old.proposal_matcher.low_threshold,
        old.fg_bg_sampler.batch_size_per_image,
        old.fg_bg_sampler.positive_fraction,
        old.box_coder.weights,
        old.score_thresh,
        old.nms_thresh,
        old.detections_per_img,
        mask_roi_pool=getattr(old, "mask_roi_pool", None),
        mask_head=getattr(old, "mask_head", None),
        mask_predictor=getattr(old, "mask_predictor", None),
        mask_loss=cfg.mask_loss,
        mask_nms_thresh=cfg.mask_nms_thresh,
        centre_predictor=(
            CentrePredictor(cfg.mask_head_channels[-1], cfg.mask_predictor_channels)
            if cfg.centre_head
            else None
        ),
        centre_loss_weight=cfg.centre_loss_weight,
        centre_map_head=CentreMapHead(cfg.fpn_channels) if cfg.centre_map else None,
        centre_map_loss_weight=cfg.centre_map_loss_weight,
        seed_count=cfg.centre_map_seeds,
        seed_threshold=cfg.centre_map_seed_threshold,
        seed_sides_px=cfg.centre_map_seed_sides_px,
        seed_in_training=cfg.centre_map_seeds_in_training,
    )
    return heads


def build_mask_rcnn_kl(cfg: ModelConfig) -> MaskRCNN:
    """Mask R-CNN with the KL mask loss of eq. (6) (Algs. c, d)."""
    m = build_model(dataclasses.replace(cfg, architecture="mask_rcnn", mask_loss="kl"))
    assert isinstance(m, MaskRCNN)
    return m


def build_mask_rcnn_ce(cfg: ModelConfig) -> MaskRCNN:
    """Mask R-CNN with the per-pixel cross entropy of eq. (5) (Alg. b)."""
    m = build_model(dataclasses.replace(cfg, architecture="mask_rcnn", mask_loss="ce"))
    assert isinstance(m, MaskRCNN)
    return m


def build_faster_rcnn(cfg: ModelConfig) -> FasterRCNN:
    """Faster R-CNN, no mask branch (Alg. a)."""
    return build_model(dataclasses.replace(cfg, architecture="faster_rcnn"))


def parameter_groups(model: nn.Module) -> dict[str, list[nn.Parameter]]:
    """Trainable parameters by part: backbone (incl. FPN), rpn, box_head, mask_head (with the
    centre head) and centre_map (the whole-image centre map, empty without one)."""
    groups: dict[str, list[nn.Parameter]] = {
        "backbone": [],
        "rpn": [],
        "box_head": [],
        "mask_head": [],
        "centre_map": [],
    }
    for name, p in model.named_parameters():
        if name.startswith(CENTRE_MAP_PREFIX):
            groups["centre_map"].append(p)
        elif name.startswith("backbone."):
            groups["backbone"].append(p)
        elif name.startswith("rpn."):
            groups["rpn"].append(p)
        elif name.startswith(("roi_heads.mask_", "roi_heads.centre_")):
            groups["mask_head"].append(p)
        else:
            groups["box_head"].append(p)
    return groups
