"""Training samples from the dataset contract (train/coco.py) as torchvision-style targets.

Per image: a float32 RGB tensor [3, H, W] in [0, 1] at the model's input size, and a target dict
``boxes`` FloatTensor[N, 4] xyxy px, ``labels`` Int64[N], ``has_mask`` bool, plus by level:

- ``"mask"``: ``masks`` uint8 [N, H, W] from the RLE (D_sb);
- ``"skeleton"``: ``nspm`` float32 [N, H, W], each plant's P_S of eq. (3) computed in its own box
  (0 outside it) from ``skeleton_px`` (D_sp);
- ``"box"``: boxes only (D_r), no mask loss;

and always ``centres`` float32 [N, 2], each plant's ``center_px`` (NaN where none is annotated),
which only a model with the centre head reads.

Resizing: *letterbox*, top-left. scale = min(W / w, H / h); the image is resized by ``scale``
(cv2 INTER_AREA when shrinking, INTER_LINEAR when growing), placed at (0, 0) and the rest padded
black; boxes, masks and skeletons are scaled by the same factor, so a model pixel (u, v) is source
pixel (u / scale, v / scale). When the aspect ratios match (1200×800 → 640×427) this is a plain
resize. The export and the edge must prepare frames the same way (the model never resizes).
P_S is computed at model resolution with σ scaled by ``scale`` (σ is in source pixels, eq. (3)).

Augmentation: horizontal and vertical flips (a top-down camera has no up), drawn from a generator
seeded by (seed, epoch, index) so a resumed run sees exactly the same samples.
"""

from __future__ import annotations

import hashlib
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import numpy.typing as npt
import torch

from train.coco import DatasetError, ImageRecord, load_coco
from train.synth.nspm import DEFAULT_SIGMA_PX, nspm_box

Target = dict[str, torch.Tensor]
MIN_BOX_SIDE_PX = 1.0
"""Boxes thinner than this after resizing are dropped (torchvision rejects degenerate boxes)."""


def letterbox_scale(width_px: int, height_px: int, out_width_px: int, out_height_px: int) -> float:
    """The factor of the top-left letterbox from (width, height) into (out_width, out_height)."""
    return min(out_width_px / width_px, out_height_px / height_px)


def letterbox(
    image: npt.NDArray[np.uint8], out_width_px: int, out_height_px: int
) -> tuple[npt.NDArray[np.uint8], float]:
    """Resize keeping aspect into a black canvas of out size, top-left; returns (canvas, scale)."""
    h, w = image.shape[:2]
    s = letterbox_scale(w, h, out_width_px, out_height_px)
    nw, nh = min(round(w * s), out_width_px), min(round(h * s), out_height_px)
    interp = cv2.INTER_AREA if s < 1 else cv2.INTER_LINEAR
    resized = cv2.resize(image, (nw, nh), interpolation=interp)
    canvas = np.zeros((out_height_px, out_width_px, *image.shape[2:]), dtype=image.dtype)
    canvas[:nh, :nw] = resized
    return canvas, s


@dataclass(frozen=True, kw_only=True)
class SampleSpec:
    width_px: int
    height_px: int
    sigma_px: float = DEFAULT_SIGMA_PX
    flip: bool = True
    seed: int = 0


def _flip_record_arrays(
    image: npt.NDArray[np.uint8],
    boxes: npt.NDArray[np.float64],
    masks: list[npt.NDArray[np.bool_] | None],
    skels: list[npt.NDArray[np.float32]],
    horizontal: bool,
    vertical: bool,
) -> tuple[
    npt.NDArray[np.uint8],
    npt.NDArray[np.float64],
    list[npt.NDArray[np.bool_] | None],
    list[npt.NDArray[np.float32]],
]:
    h, w = image.shape[:2]
    boxes = boxes.copy()
    skels = [s.copy() for s in skels]
    if horizontal:
        image = image[:, ::-1]
        boxes[:, [0, 2]] = w - boxes[:, [2, 0]]
        masks = [m[:, ::-1] if m is not None else None for m in masks]
        for s in skels:
            s[:, [0, 2]] = w - s[:, [0, 2]]
    if vertical:
        image = image[::-1]
        boxes[:, [1, 3]] = h - boxes[:, [3, 1]]
        masks = [m[::-1] if m is not None else None for m in masks]
        for s in skels:
            s[:, [1, 3]] = h - s[:, [1, 3]]
    return np.ascontiguousarray(image), boxes, masks, skels


def make_sample(
    record: ImageRecord, spec: SampleSpec, *, flip_h: bool = False, flip_v: bool = False
) -> tuple[torch.Tensor, Target]:
    """Read one image and build its input tensor and target at the model's input size."""
    read = cv2.imread(str(record.path), cv2.IMREAD_COLOR)
    if read is None:
        raise DatasetError(f"{record.path}: image missing or unreadable (image id {record.image_id})")
    bgr: npt.NDArray[np.uint8] = np.asarray(read, dtype=np.uint8)
    if bgr.shape[:2] != (record.height, record.width):
        raise DatasetError(
            f"{record.path}: image is {bgr.shape[1]}x{bgr.shape[0]} but the JSON says {record.width}x{record.height}"
        )
    level = record.annotation_level
    boxes = np.array([inst.box_xyxy_px for inst in record.instances], dtype=np.float64).reshape(-1, 4)
    masks = [inst.mask for inst in record.instances]
    skels = [inst.skeleton_px for inst in record.instances]
    if level == "mask":
        for inst in record.instances:
            if inst.mask is None:
                raise DatasetError(
                    f"image {record.image_id} is annotation_level 'mask' but annotation {inst.annotation_id} "
                    "has no RLE segmentation"
                )
    centres = np.array(
        [inst.center_px if inst.center_px is not None else (np.nan, np.nan) for inst in record.instances],
        dtype=np.float64,
    ).reshape(-1, 2)
    bgr, boxes, masks, skels = _flip_record_arrays(bgr, boxes, masks, skels, flip_h, flip_v)
    if flip_h:
        centres[:, 0] = record.width - centres[:, 0]
    if flip_v:
        centres[:, 1] = record.height - centres[:, 1]
    canvas, s = letterbox(bgr, spec.width_px, spec.height_px)
    rgb = cv2.cvtColor(canvas, cv2.COLOR_BGR2RGB)
    image = torch.from_numpy(rgb).permute(2, 0, 1).float().div_(255.0)

    boxes_px = boxes * s
    boxes_px[:, [0, 2]] = boxes_px[:, [0, 2]].clip(0, spec.width_px)
    boxes_px[:, [1, 3]] = boxes_px[:, [1, 3]].clip(0, spec.height_px)
    keep = np.flatnonzero(
        ((boxes_px[:, 2] - boxes_px[:, 0]) >= MIN_BOX_SIDE_PX)
        & ((boxes_px[:, 3] - boxes_px[:, 1]) >= MIN_BOX_SIDE_PX)
    )
    target: Target = {
        "boxes": torch.from_numpy(boxes_px[keep]).float().reshape(-1, 4),
        "labels": torch.ones(len(keep), dtype=torch.int64),
        "has_mask": torch.tensor(level in ("mask", "skeleton")),
        "image_id": torch.tensor(record.image_id),
        # Plant centres (input px; NaN where the annotation has none) for the centre head.
        "centres": torch.from_numpy(centres[keep] * s).float().reshape(-1, 2),
    }
    hw = (spec.height_px, spec.width_px)
    if level == "mask":
        out = np.zeros((len(keep), *hw), dtype=np.uint8)
        for j, i in enumerate(keep):
            m = masks[i]
            assert m is not None
            small, _ = letterbox(m.astype(np.uint8) * 255, spec.width_px, spec.height_px)
            out[j] = small >= 128
        target["masks"] = torch.from_numpy(out)
    elif level == "skeleton":
        out_f = np.zeros((len(keep), *hw), dtype=np.float32)
        for j, i in enumerate(keep):
            x0, y0, x1, y1 = boxes_px[i]
            bx = (int(np.floor(x0)), int(np.floor(y0)), int(np.ceil(x1)), int(np.ceil(y1)))
            out_f[j, bx[1] : bx[3], bx[0] : bx[2]] = nspm_box(skels[i] * s, bx, spec.sigma_px * s)
        target["nspm"] = torch.from_numpy(out_f)
    return image, target


class DetectionDataset(torch.utils.data.Dataset[tuple[torch.Tensor, Target]]):
    """Records of one or more dataset JSONs; indexed by ``(epoch, index)`` so flips are reproducible."""

    def __init__(self, *, records: Sequence[ImageRecord], spec: SampleSpec) -> None:
        if not records:
            raise DatasetError("the dataset has no images")
        self.records = list(records)
        self.spec = spec

    def __len__(self) -> int:
        return len(self.records)

    def __getitem__(self, key: tuple[int, int]) -> tuple[torch.Tensor, Target]:
        epoch, index = key
        flip_h = flip_v = False
        if self.spec.flip:
            rng = np.random.default_rng([self.spec.seed, epoch, index])
            flip_h, flip_v = (bool(b) for b in rng.integers(0, 2, size=2))
        return make_sample(self.records[index], self.spec, flip_h=flip_h, flip_v=flip_v)

    @property
    def levels(self) -> set[str]:
        return {r.annotation_level for r in self.records}


def load_records(json_paths: Sequence[str | Path]) -> list[ImageRecord]:
    """All records of the given dataset JSONs, in order (D_sp ∪ D_r is two paths)."""
    out: list[ImageRecord] = []
    for p in json_paths:
        out.extend(load_coco(p))
    return out


def epoch_order(n_images: int, *, seed: int, epoch: int) -> list[int]:
    """The shuffled image order of one epoch, a pure function of (seed, epoch)."""
    g = torch.Generator().manual_seed(seed * 1_000_003 + epoch)
    return [int(i) for i in torch.randperm(n_images, generator=g)]


def collate(batch: list[tuple[torch.Tensor, Target]]) -> tuple[list[torch.Tensor], list[Target]]:
    return [b[0] for b in batch], [b[1] for b in batch]


def data_digest(json_paths: Sequence[str | Path]) -> str:
    """sha256 over the dataset JSON files' bytes (in order), stored with every checkpoint."""
    h = hashlib.sha256()
    for p in json_paths:
        h.update(Path(p).read_bytes())
    return h.hexdigest()
