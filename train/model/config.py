"""The model's typed configuration (the ``[model]`` table of a training TOML).

One frozen dataclass, validated once; every error names the key path, e.g.
``model.backbone: must be one of (...), got 'r34'``. Keys that take one of a fixed set of values
are ``Literal`` types, their allowed values the tuples beside them (``BACKBONES`` for
``Backbone``...). Parsing helpers here are reused by the training configuration
(train/training/config.py).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any, Literal, TypeVar, get_args

from edge.toml_config import ConfigError

SEED_SIDES_PX = (64, 104, 160)
"""Default sides of the centre map's seed squares (input px): about the 5th, 50th and 95th
percentile box side of the validation sets' plants at the cart model's 576 x 384 input."""

Backbone = Literal[
    "resnet18_fpn",
    "resnet50_fpn",
    "resnet101_fpn",
    "mobilenet_v3_large_fpn",
    "efficientnet_lite0_fpn",
    "efficientnet_lite0_fpn_s16",
    "efficientnet_lite0_fpn_s16_d8",
]
BACKBONES: tuple[Backbone, ...] = get_args(Backbone)
"""resnet50/101 are the paper's (section IV); mobilenet_v3_large and efficientnet_lite0 (ImageNet
weights through ``[init] backbone_weights_path``) are the cart's; resnet18 is for tests.
``efficientnet_lite0_fpn`` reads strides 8 / 16 / 32, ``..._s16`` strides 16 / 32 only, ``..._s16_d8``
strides 16 / 32 for the RPN and the box head and a stride-8 detail map for the mask and centre heads."""
LITE0_BACKBONES: tuple[Backbone, ...] = (
    "efficientnet_lite0_fpn",
    "efficientnet_lite0_fpn_s16",
    "efficientnet_lite0_fpn_s16_d8",
)
"""The backbones whose body takes Lite0's ImageNet weights and Lite's [-1, 1] input."""
Architecture = Literal["mask_rcnn", "faster_rcnn"]
ARCHITECTURES: tuple[Architecture, ...] = get_args(Architecture)
MaskLoss = Literal["kl", "ce"]
MASK_LOSSES: tuple[MaskLoss, ...] = get_args(MaskLoss)
Norm = Literal["batch", "group", "frozen"]
NORMS: tuple[Norm, ...] = get_args(Norm)

_Choice = TypeVar("_Choice", bound=str)


def _type_name(t: type | tuple[type, ...]) -> str:
    return t.__name__ if isinstance(t, type) else " or ".join(x.__name__ for x in t)


def take(table: Mapping[str, Any], key: str, where: str, kind: type | tuple[type, ...], default: Any) -> Any:
    """Read ``table[key]`` checked against ``kind``; ``default`` ... means required."""
    path = f"{where}.{key}" if where else key
    if key not in table:
        if default is ...:
            raise ConfigError(f"{path}: required key is missing")
        return default
    value = table[key]
    if kind is float and isinstance(value, int) and not isinstance(value, bool):
        value = float(value)
    if isinstance(value, bool) and kind in (int, float):
        raise ConfigError(f"{path}: must be {_type_name(kind)}, got {value!r}")
    if not isinstance(value, kind):
        raise ConfigError(f"{path}: must be {_type_name(kind)}, got {value!r}")
    return value


def check_unknown(table: Mapping[str, Any], allowed: set[str], where: str) -> None:
    """Reject misspelt keys instead of silently using a default."""
    extra = sorted(set(table) - allowed)
    if extra:
        raise ConfigError(f"{where}: unknown key(s) {extra}; allowed: {sorted(allowed)}")


def one_of(value: str, choices: tuple[_Choice, ...], path: str) -> _Choice:
    """``value``, checked to be one of ``choices`` (typed as they are: a ``Literal`` in, one out)."""
    if value not in choices:
        raise ConfigError(f"{path}: must be one of {choices}, got {value!r}")
    return value


def positive(value: float, path: str, *, allow_zero: bool = False) -> None:
    if value < 0 or (value == 0 and not allow_zero):
        raise ConfigError(f"{path}: must be {'>= 0' if allow_zero else '> 0'}, got {value!r}")


@dataclass(frozen=True, kw_only=True)
class ModelConfig:
    """Everything that shapes the network; see configs/*.toml for commented examples.

    Input: the model sees images already resized to ``input_width_px`` × ``input_height_px``
    (the data loader letterboxes them; the export needs that fixed size) and never resizes inside.
    """

    architecture: Architecture = "mask_rcnn"
    """"mask_rcnn" (Algs. b-d) or "faster_rcnn" (Alg. a, no mask branch)."""
    mask_loss: MaskLoss = "kl"
    """"kl": eq. (6) against P_S (or a binary mask); "ce": eq. (5), torchvision's BCE on binary masks."""
    backbone: Backbone = "mobilenet_v3_large_fpn"
    norm: Norm = "batch"
    """Trainable "batch" norm, "group" norm (32 groups), or "frozen" BatchNorm (fixed statistics
    and affine: a no-op from scratch, what training from an exported ONNX file needs, whose
    BatchNorm is folded into its convolutions: train/model/from_onnx.py)."""
    fpn_channels: int = 256
    num_classes: int = 2
    """Including background (1 = nutsedge)."""
    input_width_px: int = 640
    input_height_px: int = 427
    anchor_sizes_px: tuple[tuple[int, ...], ...] | None = None
    """One tuple per FPN level the backbone really gives; None derives them from the level count."""
    anchor_aspect_ratios: tuple[float, ...] = (0.5, 1.0, 2.0)
    rpn_pre_nms_top_n_train: int = 1000
    rpn_post_nms_top_n_train: int = 1000
    rpn_pre_nms_top_n_test: int = 500
    rpn_post_nms_top_n_test: int = 300
    rpn_batch_size_per_image: int = 256
    box_batch_size_per_image: int = 128
    """RoIs sampled per image for the box head (torchvision 512; 128 made a step 2.7x cheaper, DESIGN.md)."""
    box_head_dim: int = 1024
    box_score_thresh: float = 0.05
    box_nms_thresh: float = 0.5
    """Class-wise box NMS IoU; with overlapping plants, 0.5 caps recall (see mask_nms_thresh)."""
    mask_nms_thresh: float | None = None
    """If set, box NMS runs at box_nms_thresh and a second, mask-IoU suppression at this IoU (eval only)."""
    detections_per_img: int = 100
    mask_resolution: int = 28
    """M of the M×M mask (even); the mask RoIAlign samples M/2 and the predictor upsamples ×2."""
    mask_head_channels: tuple[int, ...] = (256, 256, 256, 256)
    """3×3 conv widths of the mask head (torchvision: four of 256; lighter for the cart)."""
    mask_predictor_channels: int = 256
    centre_head: bool = False
    """Add the plant-centre head (train/model/centre_head.py) on the mask head's features."""
    centre_loss_weight: float = 0.2
    """Weight of its loss (a spatial cross entropy, ~2-7 nats) against the mask loss (~0.2)."""
    centre_map: bool = False
    """Add the whole-image plant-centre map (train/model/centre_map.py) on the backbone's
    stride-8 ``detail`` map: its peaks keep true neighbours through duplicate removal."""
    centre_map_loss_weight: float = 1.0
    centre_map_peak_threshold: float = 0.4
    """A cell of the centre map at least this probable and no lower than its 8 neighbours is a
    plant centre (exported in ``nutsedge.postprocess``; the edge applies it)."""
    centre_map_seeds: int = 0
    """At inference, the map's this many strongest peaks (at least ``centre_map_seed_threshold``)
    also become proposals, one square of each of ``centre_map_seed_sides_px`` (input px) centred
    on each (train/model/centre_map.py ``seed_proposals``); 0 = the RPN's proposals only."""
    centre_map_seed_threshold: float = 0.2
    centre_map_seed_sides_px: tuple[int, ...] = SEED_SIDES_PX
    centre_map_seeds_in_training: bool = False
    """Hand the box head the seeds in training too (before the RoIs are sampled, so a seed square
    overlapping a plant is a positive RoI), so it learns to score and refine what it is handed at
    inference; False = seeds at inference only."""

    def __post_init__(self) -> None:
        w = "model"
        one_of(self.architecture, ARCHITECTURES, f"{w}.architecture")
        one_of(self.mask_loss, MASK_LOSSES, f"{w}.mask_loss")
        one_of(self.backbone, BACKBONES, f"{w}.backbone")
        one_of(self.norm, NORMS, f"{w}.norm")
        for name in (
            "fpn_channels",
            "input_width_px",
            "input_height_px",
            "rpn_pre_nms_top_n_train",
            "rpn_post_nms_top_n_train",
            "rpn_pre_nms_top_n_test",
            "rpn_post_nms_top_n_test",
            "rpn_batch_size_per_image",
            "box_batch_size_per_image",
            "box_head_dim",
            "detections_per_img",
            "mask_predictor_channels",
        ):
            positive(getattr(self, name), f"{w}.{name}")
        if self.num_classes < 2:
            raise ConfigError(
                f"{w}.num_classes: must be >= 2 (background + nutsedge), got {self.num_classes}"
            )
        if self.norm == "group" and self.fpn_channels % 32:
            raise ConfigError(
                f"{w}.fpn_channels: must be a multiple of 32 with norm='group', got {self.fpn_channels}"
            )
        if self.centre_head and not self.has_mask:
            raise ConfigError(f"{w}.centre_head: needs architecture 'mask_rcnn' (it sits on the mask head)")
        if self.centre_map and not self.has_mask:
            raise ConfigError(f"{w}.centre_map: needs architecture 'mask_rcnn' (its peaks act on the masks)")
        if not 0.0 < self.centre_map_loss_weight <= 100.0:
            raise ConfigError(
                f"{w}.centre_map_loss_weight: must be in (0, 100], got {self.centre_map_loss_weight}"
            )
        if not 0.0 < self.centre_map_peak_threshold < 1.0:
            raise ConfigError(
                f"{w}.centre_map_peak_threshold: must be in (0, 1), got {self.centre_map_peak_threshold}"
            )
        if not 0 <= self.centre_map_seeds <= 200:
            raise ConfigError(f"{w}.centre_map_seeds: must be in [0, 200], got {self.centre_map_seeds}")
        if self.centre_map_seeds and not self.centre_map:
            raise ConfigError(
                f"{w}.centre_map_seeds: needs model.centre_map = true (the seeds are its peaks)"
            )
        if self.centre_map_seeds_in_training and not self.centre_map_seeds:
            raise ConfigError(
                f"{w}.centre_map_seeds_in_training: needs model.centre_map_seeds > 0 (no seeds to train on)"
            )
        if not 0.0 < self.centre_map_seed_threshold < 1.0:
            raise ConfigError(
                f"{w}.centre_map_seed_threshold: must be in (0, 1), got {self.centre_map_seed_threshold}"
            )
        if not self.centre_map_seed_sides_px or any(v <= 0 for v in self.centre_map_seed_sides_px):
            raise ConfigError(f"{w}.centre_map_seed_sides_px: must be a non-empty list of px > 0")
        if not 0.0 < self.centre_loss_weight <= 100.0:
            raise ConfigError(f"{w}.centre_loss_weight: must be in (0, 100], got {self.centre_loss_weight}")
        if self.mask_resolution < 4 or self.mask_resolution % 2:
            raise ConfigError(f"{w}.mask_resolution: must be an even number >= 4, got {self.mask_resolution}")
        for name in ("box_score_thresh", "box_nms_thresh"):
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                raise ConfigError(f"{w}.{name}: must be in [0, 1], got {v}")
        if self.mask_nms_thresh is not None and not 0.0 < self.mask_nms_thresh <= 1.0:
            raise ConfigError(f"{w}.mask_nms_thresh: must be in (0, 1], got {self.mask_nms_thresh}")
        if not self.mask_head_channels or any(c <= 0 for c in self.mask_head_channels):
            raise ConfigError(f"{w}.mask_head_channels: must be a non-empty list of ints > 0")
        if any(r <= 0 for r in self.anchor_aspect_ratios) or not self.anchor_aspect_ratios:
            raise ConfigError(f"{w}.anchor_aspect_ratios: must be a non-empty list of numbers > 0")
        if self.anchor_sizes_px is not None and (
            not self.anchor_sizes_px or any(not lvl or min(lvl) <= 0 for lvl in self.anchor_sizes_px)
        ):
            raise ConfigError(f"{w}.anchor_sizes_px: must be a non-empty list of non-empty lists of px > 0")

    @property
    def has_mask(self) -> bool:
        return self.architecture == "mask_rcnn"

    @classmethod
    def from_table(cls, table: Mapping[str, Any], where: str = "model") -> ModelConfig:
        """Build from a parsed TOML table, naming ``where.key`` in every error."""
        names = {f.name for f in fields(cls)}
        check_unknown(table, names, where)
        kw: dict[str, Any] = {}
        for f in fields(cls):
            if f.name not in table:
                continue
            v = table[f.name]
            path = f"{where}.{f.name}"
            if f.name == "anchor_sizes_px":
                if not isinstance(v, list) or not all(
                    isinstance(lvl, list) and all(isinstance(s, int) for s in lvl) for lvl in v
                ):
                    raise ConfigError(
                        f"{path}: must be a list of lists of ints, e.g. [[32], [64]], got {v!r}"
                    )
                kw[f.name] = tuple(tuple(lvl) for lvl in v)
            elif f.name in ("anchor_aspect_ratios", "mask_head_channels", "centre_map_seed_sides_px"):
                item = float if f.name == "anchor_aspect_ratios" else int
                if not isinstance(v, list) or not all(
                    isinstance(x, (int, float)) and not isinstance(x, bool) for x in v
                ):
                    raise ConfigError(f"{path}: must be a list of numbers, got {v!r}")
                if item is int and not all(isinstance(x, int) for x in v):
                    raise ConfigError(f"{path}: must be a list of ints, got {v!r}")
                kw[f.name] = tuple(item(x) for x in v)
            elif f.name == "mask_nms_thresh":
                kw[f.name] = take(table, f.name, where, float, None)
            else:
                default = getattr(cls, f.name)
                kind: type = type(default)
                kw[f.name] = take(table, f.name, where, kind, default)
        return cls(**kw)
