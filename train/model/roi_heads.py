"""RoI heads with a switchable mask loss (eq. (5) CE / eq. (6) KL) and mixed annotation levels.

Why a subclass overriding ``forward`` rather than patching ``roi_heads.maskrcnn_loss``: the
module-level function is global state shared by every model in the process (a KL model and a CE
model could not coexist, e.g. in a test), and its signature cannot see which images are box-only.
The override copies torchvision 0.29's ``RoIHeads.forward`` minus keypoints and changes three
things: (1) only images whose target says ``has_mask`` send their positive RoIs to the mask loss,
so box-only images (D_r) give box and RPN losses only; (2) the mask target is ``nspm`` (P_S) when
the image has one, else the binary ``masks``; (3) at inference an optional mask-IoU suppression
runs after box NMS (train/model/suppression.py). With a ``centre_predictor``
(train/model/centre_head.py) the mask head's features also give each RoI a plant centre: a
``loss_centre`` in training (images whose target has ``centres``), ``centres`` [N, 2] image px
at inference. With a ``centre_map_head`` (train/model/centre_map.py) the backbone's ``detail``
map also gives the whole-image plant-centre map: ``loss_centre_map`` in training (images whose
plants all have known ``centres``), ``centre_map`` [1, h, w] (probabilities) per image at inference;
with ``seed_count`` > 0 its strongest peaks also become proposals for the box head at inference
(``seed_proposals``), so a plant the RPN gave no good box still reaches the box and mask heads;
with ``seed_in_training`` also in training, before the RoIs are sampled (the box head then learns
to score and refine the squares it will be handed at inference).
"""

from __future__ import annotations

from typing import Any

import torch
from torch import nn
from torchvision.models.detection.roi_heads import RoIHeads, fastrcnn_loss, maskrcnn_inference

from train.model.backbones import DETAIL
from train.model.centre_head import centre_loss, centres_from_logits
from train.model.centre_map import (
    CentreMapHead,
    centre_map_loss,
    centre_map_target,
    seed_proposals,
)
from train.model.config import SEED_SIDES_PX
from train.model.losses import ce_mask_loss, kl_mask_loss
from train.model.suppression import mask_nms

CENTRE_MAP_PREFIX = "roi_heads.centre_map_head."
"""Names of the centre map's parameters (its own training part, ``centre_map``)."""


class MaskTargetError(ValueError):
    """A mask-level image's target lacks what the configured mask loss needs."""


def image_has_mask(target: dict[str, torch.Tensor]) -> bool:
    """The ``has_mask`` flag of a target, or, without it, whether it carries masks or nspm."""
    flag = target.get("has_mask")
    if flag is not None:
        return bool(flag)
    return "masks" in target or "nspm" in target


class NutsedgeRoIHeads(RoIHeads):  # torchvision ships no types: the base is Any to mypy
    """torchvision RoIHeads plus ``mask_loss`` ("kl" | "ce"), ``mask_nms_thresh`` (or None) and
    an optional ``centre_predictor`` whose loss is weighted by ``centre_loss_weight`` and an
    optional ``centre_map_head`` (weight ``centre_map_loss_weight``)."""

    def __init__(
        self,
        *args: Any,
        mask_loss: str = "kl",
        mask_nms_thresh: float | None = None,
        centre_predictor: nn.Module | None = None,
        centre_loss_weight: float = 0.2,
        centre_map_head: CentreMapHead | None = None,
        centre_map_loss_weight: float = 1.0,
        seed_count: int = 0,
        seed_threshold: float = 0.2,
        seed_sides_px: tuple[int, ...] = SEED_SIDES_PX,
        seed_in_training: bool = False,
        **kwargs: Any,
    ):
        super().__init__(*args, **kwargs)
        if mask_loss not in ("kl", "ce"):
            raise ValueError(f"mask_loss must be 'kl' or 'ce', got {mask_loss!r}")
        self.mask_loss = mask_loss
        self.mask_nms_thresh = mask_nms_thresh
        self.centre_predictor = centre_predictor
        self.centre_loss_weight = centre_loss_weight
        self.centre_map_head = centre_map_head
        self.centre_map_loss_weight = centre_map_loss_weight
        self.seed_count = seed_count
        self.seed_threshold = seed_threshold
        self.seed_sides_px = seed_sides_px
        self.seed_in_training = seed_in_training

    def check_targets(self, targets: list[dict[str, torch.Tensor]] | None) -> None:
        if targets is None:
            raise ValueError("targets should not be None")
        for i, t in enumerate(targets):
            if "boxes" not in t or "labels" not in t:
                raise ValueError(f"targets[{i}] needs 'boxes' and 'labels'")

    def _mask_target(self, t: dict[str, torch.Tensor], i: int) -> torch.Tensor:
        if self.mask_loss == "kl":
            if "nspm" in t:
                return t["nspm"].float()
            if "masks" in t:
                return t["masks"].float()
            raise MaskTargetError(f"targets[{i}] has has_mask but neither 'nspm' nor 'masks'")
        if "masks" not in t:
            raise MaskTargetError(
                f"targets[{i}]: mask_loss 'ce' (eq. (5)) needs binary 'masks' (annotation_level 'mask'); "
                "skeleton-level images give P_S, use mask_loss 'kl'"
            )
        return t["masks"].float()

    def forward(  # mirrors torchvision 0.29's RoIHeads.forward so the two can be diffed
        self,
        features: dict[str, torch.Tensor],
        proposals: list[torch.Tensor],
        image_shapes: list[tuple[int, int]],
        targets: list[dict[str, torch.Tensor]] | None = None,
    ) -> tuple[list[dict[str, torch.Tensor]], dict[str, torch.Tensor]]:
        if targets is not None:
            for t in targets:
                if t["boxes"].dtype not in (torch.float, torch.double, torch.half):
                    raise TypeError(f"target boxes must be float, got {t['boxes'].dtype}")
                if t["labels"].dtype != torch.int64:
                    raise TypeError(f"target labels must be int64, got {t['labels'].dtype}")

        map_logits = None
        if self.centre_map_head is not None:
            map_logits = self._centre_map_logits(features, image_shapes)
        if map_logits is not None and self.seed_count > 0 and (not self.training or self.seed_in_training):
            assert self.centre_map_head is not None
            # Proposals grown from the map's peaks, beside the RPN's (train/model/centre_map.py);
            # in training (``seed_in_training``) before sampling, so the box head learns them.
            seeds = seed_proposals(
                torch.sigmoid(map_logits.detach().float()),
                image_shapes,
                stride_px=self.centre_map_head.stride_px,
                count=self.seed_count,
                threshold=self.seed_threshold,
                sides_px=self.seed_sides_px,
            )
            proposals = [torch.cat([p, sd.to(p.dtype)]) for p, sd in zip(proposals, seeds, strict=True)]

        if self.training:
            proposals, matched_idxs, labels, regression_targets = self.select_training_samples(
                proposals, targets
            )
        else:
            labels = None
            regression_targets = None
            matched_idxs = None

        box_features = self.box_roi_pool(features, proposals, image_shapes)
        box_features = self.box_head(box_features)
        class_logits, box_regression = self.box_predictor(box_features)

        result: list[dict[str, torch.Tensor]] = []
        losses: dict[str, torch.Tensor] = {}
        if self.training:
            assert labels is not None and regression_targets is not None
            loss_classifier, loss_box_reg = fastrcnn_loss(
                class_logits, box_regression, labels, regression_targets
            )
            losses = {"loss_classifier": loss_classifier, "loss_box_reg": loss_box_reg}
        else:
            boxes, scores, det_labels = self.postprocess_detections(
                class_logits, box_regression, proposals, image_shapes
            )
            for b, s, lab in zip(boxes, scores, det_labels, strict=True):
                result.append({"boxes": b, "labels": lab, "scores": s})

        if map_logits is not None:
            self._centre_map(map_logits, targets, result, losses)

        if not self.has_mask():
            return result, losses

        if self.training:
            assert targets is not None and matched_idxs is not None and labels is not None
            mask_proposals: list[torch.Tensor] = []
            pos_matched_idxs: list[torch.Tensor] = []
            gt_maps: list[torch.Tensor] = []
            for img_id, t in enumerate(targets):
                if image_has_mask(t):
                    pos = torch.where(labels[img_id] > 0)[0]
                    gt_maps.append(self._mask_target(t, img_id))
                else:  # box-only image (D_r): no RoI of it reaches the mask loss
                    pos = labels[img_id].new_zeros((0,))
                    gt_maps.append(proposals[img_id].new_zeros((0, 1, 1)))
                mask_proposals.append(proposals[img_id][pos])
                pos_matched_idxs.append(matched_idxs[img_id][pos])
            # The mask head runs even on zero RoIs, so its parameters stay in the graph (DDP).
            mask_features = self.mask_head(self.mask_roi_pool(features, mask_proposals, image_shapes))
            mask_logits = self.mask_predictor(mask_features)
            gt_labels = [t["labels"] for t in targets]
            loss_fn = kl_mask_loss if self.mask_loss == "kl" else ce_mask_loss
            losses["loss_mask"] = loss_fn(mask_logits, mask_proposals, gt_maps, gt_labels, pos_matched_idxs)
            if self.centre_predictor is not None:
                gt_centres = [_centres_or_nan(t) for t in targets]
                losses["loss_centre"] = self.centre_loss_weight * centre_loss(
                    self.centre_predictor(mask_features), mask_proposals, gt_centres, pos_matched_idxs
                )
            return result, losses

        mask_proposals = [r["boxes"] for r in result]
        mask_features = self.mask_head(self.mask_roi_pool(features, mask_proposals, image_shapes))
        mask_logits = self.mask_predictor(mask_features)
        masks_probs = maskrcnn_inference(mask_logits, [r["labels"] for r in result])
        keys = ["boxes", "labels", "scores", "masks"]
        if self.centre_predictor is not None:
            centres = centres_from_logits(self.centre_predictor(mask_features), torch.cat(mask_proposals))
            if len(result) == 1:  # the export's one image: no split, whose sizes tracing would fix
                result[0]["centres"] = centres
            else:
                for r, c in zip(result, centres.split([len(b) for b in mask_proposals]), strict=True):
                    r["centres"] = c
            keys.append("centres")
        for mask_prob, r, hw in zip(masks_probs, result, image_shapes, strict=True):
            r["masks"] = mask_prob
            if self.mask_nms_thresh is not None and r["boxes"].shape[0] > 1:
                keep = mask_nms(r["boxes"], r["scores"], mask_prob, hw, self.mask_nms_thresh)
                for k in keys:
                    r[k] = r[k][keep]
        return result, losses

    def _centre_map_logits(
        self, features: dict[str, torch.Tensor], image_shapes: list[tuple[int, int]]
    ) -> torch.Tensor:
        """The centre map's logits [B, h, w], h × w = the input's size / stride rounded up: the
        cells of the transform's padding (to a multiple of 32) are cut off, so the map's size
        follows the input alone."""
        assert self.centre_map_head is not None
        stride = self.centre_map_head.stride_px
        h = -(-max(hw[0] for hw in image_shapes) // stride)
        w = -(-max(hw[1] for hw in image_shapes) // stride)
        return self.centre_map_head(features[DETAIL])[:, :h, :w]

    def _centre_map(
        self,
        logits: torch.Tensor,
        targets: list[dict[str, torch.Tensor]] | None,
        result: list[dict[str, torch.Tensor]],
        losses: dict[str, torch.Tensor],
    ) -> None:
        """The centre map's loss (training) or each image's ``centre_map`` [1, h, w] (inference)."""
        assert self.centre_map_head is not None
        stride = self.centre_map_head.stride_px
        h, w = int(logits.shape[1]), int(logits.shape[2])
        if self.training:
            assert targets is not None
            centres = [_centres_or_nan(t) for t in targets]
            # An image with a plant of unknown centre would teach that plant's cells as
            # background: such images give the map no loss (box-only and real-photo sets).
            known = [i for i, c in enumerate(centres) if bool(torch.isfinite(c).all())]
            if not known:
                losses["loss_centre_map"] = logits.sum() * 0
                return
            maps = torch.stack(
                [centre_map_target(centres[i], targets[i]["boxes"], (h, w), stride) for i in known]
            )
            losses["loss_centre_map"] = self.centre_map_loss_weight * centre_map_loss(logits[known], maps)
        else:
            probs = torch.sigmoid(logits.float())
            for i, r in enumerate(result):
                r["centre_map"] = probs[i : i + 1]


def _centres_or_nan(t: dict[str, torch.Tensor]) -> torch.Tensor:
    """A target's ``centres`` [N, 2] (image px), or NaN rows when it carries none."""
    c = t.get("centres")
    if c is not None:
        return c.float()
    return t["boxes"].new_full((t["boxes"].shape[0], 2), float("nan"))
