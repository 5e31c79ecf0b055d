"""The dataset contract (DESIGN.md "Dataset"): COCO instance JSON plus skeletons.

Layout of a dataset folder written by ``nutsedge synth images``::

    images/000000.jpg ...   the synthetic images
    annotations.json        everything known (the ground truth): masks, skeletons, centres
    coco_sb.json            D_sb view: annotation_level "mask", binary masks, no skeletons
    coco_sp.json            D_sp view: annotation_level "skeleton", skeletons, no masks

Each image: ``id, file_name (relative to the JSON's folder), width, height,
annotation_level ("box" | "mask" | "skeleton")`` and optional ``value_scale`` (HSV V factor).
Each annotation: ``id, image_id, category_id (1 = nutsedge), bbox [x, y, w, h] px, area,
iscrowd 0``, and optionally ``segmentation`` (COCO *uncompressed* RLE ``{"size": [h, w],
"counts": [...]}``, column-major, exact), ``skeleton`` ([[u1, v1, u2, v2], ...] px),
``center_px`` ([u, v], the point the leaves radiate from), ``template_id``,
``occluded_fraction`` (share of the plant's pixels hidden by plants pasted above it).
Box-only images (D_r) contribute no mask loss.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

ANNOTATION_LEVELS = ("box", "mask", "skeleton")
CATEGORY = {"id": 1, "name": "nutsedge", "supercategory": "weed"}


class DatasetError(ValueError):
    """A dataset file is missing, malformed, or breaks the contract above."""


def rle_encode(mask: npt.NDArray[np.bool_]) -> dict[str, Any]:
    """COCO uncompressed RLE of a boolean [H, W] mask (column-major, starts with a 0-run)."""
    h, w = mask.shape
    flat = np.asarray(mask, dtype=np.uint8).ravel(order="F")
    if flat.size == 0:
        return {"size": [h, w], "counts": []}
    change = np.flatnonzero(np.diff(flat)) + 1
    bounds = np.concatenate([[0], change, [flat.size]])
    counts = np.diff(bounds).tolist()
    if flat[0] == 1:
        counts = [0, *counts]
    return {"size": [int(h), int(w)], "counts": [int(c) for c in counts]}


def rle_counts_from_string(s: str) -> list[int]:
    """The run lengths of a *compressed* COCO RLE string (pycocotools' ``rleFrString``: 6-bit
    groups offset by 48, sign-extended, each count after the second a delta to the one two back)."""
    counts: list[int] = []
    p = 0
    while p < len(s):
        x, k, more = 0, 0, True
        while more:
            if p >= len(s):
                raise DatasetError("compressed RLE string ends inside a number")
            c = ord(s[p]) - 48
            if not 0 <= c < 64:
                raise DatasetError(f"compressed RLE string has a character out of range: {s[p]!r}")
            x |= (c & 0x1F) << (5 * k)
            more = bool(c & 0x20)
            p += 1
            k += 1
            if not more and (c & 0x10):
                x |= -1 << (5 * k)
        if len(counts) > 2:
            x += counts[-2]
        counts.append(x)
    return counts


def rle_counts_to_string(counts: list[int]) -> str:
    """Inverse of :func:`rle_counts_from_string` (pycocotools' ``rleToString``)."""
    out = []
    for i, c in enumerate(counts):
        x = c - counts[i - 2] if i > 2 else c
        more = True
        while more:
            ch = x & 0x1F
            x >>= 5
            more = x != -1 if ch & 0x10 else x != 0
            if more:
                ch |= 0x20
            out.append(chr(ch + 48))
    return "".join(out)


def polygons_decode(polygons: Any, height: int, width: int) -> npt.NDArray[np.bool_]:
    """A COCO polygon segmentation ``[[x1, y1, x2, y2, ...], ...]`` rasterised at [height, width]."""
    import cv2

    if not isinstance(polygons, list) or not polygons:
        raise DatasetError("polygon segmentation must be a non-empty list of [x1, y1, x2, y2, ...] lists")
    mask = np.zeros((height, width), np.uint8)
    for k, poly in enumerate(polygons):
        try:
            xy = np.asarray(poly, dtype=np.float64).reshape(-1, 2)
        except (TypeError, ValueError) as exc:
            raise DatasetError(f"polygon {k} is not a flat list of numbers ({exc})") from exc
        if len(xy) < 3 or not np.all(np.isfinite(xy)):
            raise DatasetError(f"polygon {k} needs at least 3 finite points, got {len(xy)}")
        cv2.fillPoly(mask, [np.round(xy - 0.5).astype(np.int32)], 1)
    return mask.astype(bool)


def segmentation_decode(seg: Any, height: int, width: int) -> npt.NDArray[np.bool_]:
    """Any COCO segmentation (polygons, uncompressed or compressed RLE) as a [height, width] mask."""
    if isinstance(seg, list):
        return polygons_decode(seg, height, width)
    if isinstance(seg, dict) and isinstance(seg.get("counts"), str):
        seg = {"size": seg.get("size"), "counts": rle_counts_from_string(seg["counts"])}
    if not isinstance(seg, dict):
        raise DatasetError(f"segmentation must be polygons or an RLE object, got {type(seg).__name__}")
    mask = rle_decode(seg)
    if mask.shape != (height, width):
        raise DatasetError(f"RLE size {list(mask.shape)} is not the image's [{height}, {width}]")
    return mask


def rle_decode(rle: dict[str, Any]) -> npt.NDArray[np.bool_]:
    """Inverse of :func:`rle_encode`; raises DatasetError on a malformed RLE."""
    try:
        h, w = (int(x) for x in rle["size"])
        counts = np.asarray(rle["counts"], dtype=np.int64)
    except (KeyError, TypeError, ValueError) as exc:
        raise DatasetError(f"segmentation is not an uncompressed COCO RLE: {exc}") from exc
    if counts.sum() != h * w or np.any(counts < 0):
        raise DatasetError(f"RLE counts sum to {int(counts.sum())}, expected {h}*{w}={h * w}")
    values = (np.arange(len(counts)) % 2).astype(bool)
    flat = np.repeat(values, counts)
    return flat.reshape((w, h)).T.copy()


def _category_id(doc: dict[str, Any], path: Path, category: str | None) -> int | None:
    """The category id to keep (None: keep all, the file has at most one category)."""
    cats = doc.get("categories") or []
    names = {str(c.get("name")): int(c["id"]) for c in cats if isinstance(c, dict) and "id" in c}
    if category is not None:
        if category not in names:
            raise DatasetError(
                f"{path}: no category named {category!r}; categories: {sorted(names) or 'none'}"
            )
        return names[category]
    used = {int(a.get("category_id", 1)) for a in doc["annotations"] if isinstance(a, dict)}
    if len(used) > 1:
        raise DatasetError(
            f"{path}: annotations of {len(used)} categories ({sorted(names) or sorted(used)}); "
            "the detector is single-class: choose one (e.g. --category NAME)"
        )
    return None


@dataclass(frozen=True)
class Instance:
    """One plant of one image, in pixels of that image."""

    box_xywh_px: tuple[float, float, float, float]
    mask: npt.NDArray[np.bool_] | None = None
    skeleton_px: npt.NDArray[np.float32] = field(default_factory=lambda: np.zeros((0, 4), np.float32))
    center_px: tuple[float, float] | None = None
    annotation_id: int = 0
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def box_xyxy_px(self) -> tuple[float, float, float, float]:
        x, y, w, h = self.box_xywh_px
        return (x, y, x + w, y + h)


@dataclass(frozen=True)
class ImageRecord:
    image_id: int
    path: Path
    width: int
    height: int
    annotation_level: str
    instances: tuple[Instance, ...]


def load_coco(
    json_path: str | Path, *, decode_masks: bool = True, category: str | None = None
) -> list[ImageRecord]:
    """Read a dataset JSON into records; every contract break names the file and the entry.

    Segmentations may be polygons, uncompressed or compressed RLE (never silently dropped).
    ``category`` keeps the annotations of the category of that name; without it a file with
    more than one category is refused, listing them (the detector is single-class).
    """
    path = Path(json_path)
    try:
        doc = json.loads(path.read_text())
    except FileNotFoundError as exc:
        raise DatasetError(f"{path}: no such dataset file") from exc
    except json.JSONDecodeError as exc:
        raise DatasetError(f"{path}: not JSON ({exc})") from exc
    for key in ("images", "annotations"):
        if not isinstance(doc.get(key), list):
            raise DatasetError(f"{path}: missing list {key!r}; is this a COCO instance file?")
    keep_category = _category_id(doc, path, category)
    sizes: dict[int, tuple[int, int]] = {}
    for j, img in enumerate(doc["images"]):
        try:
            sizes[int(img["id"])] = (int(img["height"]), int(img["width"]))
        except (KeyError, TypeError, ValueError) as exc:
            raise DatasetError(f"{path}: images[{j}]: needs id, file_name, width, height ({exc})") from exc
    by_image: dict[int, list[Instance]] = {}
    for i, ann in enumerate(doc["annotations"]):
        where = f"{path}: annotations[{i}]"
        if keep_category is not None and int(ann.get("category_id", 1)) != keep_category:
            continue
        try:
            image_id = int(ann["image_id"])
            x, y, w, h = (float(v) for v in ann["bbox"])
        except (KeyError, TypeError, ValueError) as exc:
            raise DatasetError(f"{where}: needs image_id and bbox [x, y, w, h] ({exc})") from exc
        if w < 0 or h < 0:
            raise DatasetError(f"{where}: bbox has negative size {ann['bbox']}")
        mask = None
        seg = ann.get("segmentation")
        if decode_masks and seg is not None and seg != []:
            if image_id not in sizes:
                raise DatasetError(f"{where}: image_id {image_id} is not in 'images'")
            try:
                mask = segmentation_decode(seg, *sizes[image_id])
            except DatasetError as exc:
                raise DatasetError(f"{where}: {exc}") from exc
        skel = np.asarray(ann.get("skeleton", []), dtype=np.float32).reshape(-1, 4)
        centre = ann.get("center_px")
        known = {"id", "image_id", "bbox", "segmentation", "skeleton", "center_px", "category_id"}
        by_image.setdefault(image_id, []).append(
            Instance(
                box_xywh_px=(x, y, w, h),
                mask=mask,
                skeleton_px=skel,
                center_px=(float(centre[0]), float(centre[1])) if centre is not None else None,
                annotation_id=int(ann.get("id", i)),
                extra={k: v for k, v in ann.items() if k not in known},
            )
        )
    records = []
    for j, img in enumerate(doc["images"]):
        where = f"{path}: images[{j}]"
        try:
            image_id = int(img["id"])
            level = str(img.get("annotation_level", "mask"))
            rec = ImageRecord(
                image_id=image_id,
                path=path.parent / str(img["file_name"]),
                width=int(img["width"]),
                height=int(img["height"]),
                annotation_level=level,
                instances=tuple(by_image.get(image_id, [])),
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise DatasetError(f"{where}: needs id, file_name, width, height ({exc})") from exc
        if level not in ANNOTATION_LEVELS:
            raise DatasetError(f"{where}: annotation_level {level!r} is not one of {ANNOTATION_LEVELS}")
        records.append(rec)
    return records
