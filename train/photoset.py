"""Real labelled photos as datasets of the project's contract (train/coco.py): the paper's raw set
D_r for training (box level) and test sets D_t for evaluation (mask level).

Two sources:

- a **class-mask folder** (photos + single-channel PNGs of the same stem, one class per pixel,
  e.g. ../shared/data/carrot-weed, Lameski et al. 2017): one instance per connected component of
  the chosen class (after a closing of ``merge_px`` that joins leaves split by a thin gap),
  components under ``min_area_px`` dropped;
- a **labelme folder**: one instance per polygon whose ``label`` is the chosen one (every label
  seen and skipped is reported), rectangles with that label are box-only instances.

Real labels have no skeleton and no plant centre: both are *derived* from the mask
(train.materials.masks.derive_skeleton) and every such annotation says so
(``"skeleton_source": "derived"``, ``"center_source": "derived"``), as does the image
(``"labels": "derived-skeletons"``), so `nutsedge eval` can flag the metrics built on them.
Images keep their own size; ``file_name`` points at the photo relative to the JSON's folder
(nothing is copied), and ``lighting`` is the photo's mean HSV value (0-255), used by the split.
"""

from __future__ import annotations

import json
import os
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt

from train.coco import ANNOTATION_LEVELS, DatasetError, rle_encode
from train.materials.labelme import read_labelme_doc
from train.materials.library import LibraryError, brightness, read_rgb
from train.materials.masks import derive_skeleton, read_class_mask

PHOTO_SUFFIXES = (".jpg", ".jpeg", ".png")

Progress = Callable[[int, int, str], None]


@dataclass(frozen=True)
class PhotoInstance:
    mask: npt.NDArray[np.bool_] | None
    box_xyxy_px: tuple[float, float, float, float]


@dataclass
class PhotoLabels:
    path: Path
    width: int
    height: int
    lighting: float
    instances: list[PhotoInstance] = field(default_factory=list)


def photos_in(folder: Path) -> list[Path]:
    if not folder.is_dir():
        raise DatasetError(f"{folder}: not a folder of photos")
    out = sorted(p for p in folder.iterdir() if p.suffix.lower() in PHOTO_SUFFIXES)
    if not out:
        raise DatasetError(f"{folder}: no {'/'.join(PHOTO_SUFFIXES)} photos found")
    return out


def components(
    binary: npt.NDArray[np.bool_], *, min_area_px: int, merge_px: int
) -> list[npt.NDArray[np.bool_]]:
    """Connected components (8-connected) of ``binary`` after a closing of ``merge_px``, each
    returned as the original pixels it covers; components under ``min_area_px`` are dropped."""
    joined = binary.astype(np.uint8)
    if merge_px > 0:
        k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * merge_px + 1, 2 * merge_px + 1))
        joined = np.asarray(cv2.morphologyEx(joined, cv2.MORPH_CLOSE, k), dtype=np.uint8)
    n, labels = cv2.connectedComponents(joined, connectivity=8)
    out = []
    for k_ in range(1, n):
        comp = (labels == k_) & binary
        if int(comp.sum()) >= min_area_px:
            out.append(comp)
    return out


def _box(mask: npt.NDArray[np.bool_]) -> tuple[float, float, float, float]:
    vs, us = np.nonzero(mask)
    return (float(us.min()), float(vs.min()), float(us.max() + 1), float(vs.max() + 1))


def labels_from_mask_folder(
    images_dir: Path,
    masks_dir: Path,
    *,
    class_id: int,
    min_area_px: int = 400,
    merge_px: int = 5,
    only: Sequence[str] | None = None,
    progress: Progress | None = None,
) -> list[PhotoLabels]:
    """One :class:`PhotoLabels` per photo that has a mask PNG of the same stem."""
    photos = photos_in(images_dir)
    if only is not None:
        keep = set(only)
        photos = [p for p in photos if p.stem in keep or p.name in keep]
        if not photos:
            raise DatasetError(f"{images_dir}: none of the photos named by the split ({len(keep)}) is here")
    out = []
    for i, photo in enumerate(photos):
        mask_path = masks_dir / f"{photo.stem}.png"
        if not mask_path.exists():
            raise DatasetError(f"{photo}: no mask {mask_path.name} in {masks_dir}")
        try:
            rgb = read_rgb(photo)
            cm = read_class_mask(mask_path, rgb.shape[:2])
        except LibraryError as exc:
            raise DatasetError(str(exc)) from exc
        present = sorted(int(v) for v in np.unique(cm))
        if class_id not in present and i == 0 and len(photos) == 1:
            raise DatasetError(f"{mask_path}: class {class_id} does not occur (classes present: {present})")
        labels = PhotoLabels(path=photo, width=rgb.shape[1], height=rgb.shape[0], lighting=brightness(rgb))
        for comp in components(cm == class_id, min_area_px=min_area_px, merge_px=merge_px):
            labels.instances.append(PhotoInstance(mask=comp, box_xyxy_px=_box(comp)))
        out.append(labels)
        if progress is not None:
            progress(i + 1, len(photos), photo.name)
    return out


@dataclass(frozen=True)
class LabelmeScan:
    photos: list[PhotoLabels]
    labels_seen: Counter[str]
    """How many shapes carried each label, over every file."""


def labels_from_labelme(
    paths: Sequence[Path], *, label: str, progress: Progress | None = None
) -> LabelmeScan:
    """Polygons (and rectangles) labelled ``label`` of each labelme file; other labels counted and
    skipped. Raises DatasetError when no shape at all carries ``label``, listing the labels seen."""
    seen: Counter[str] = Counter()
    photos = []
    for i, path in enumerate(paths):
        try:
            doc, shapes = read_labelme_doc(Path(path))
        except LibraryError as exc:
            raise DatasetError(str(exc)) from exc
        if not doc.get("imagePath"):
            raise DatasetError(f"{path}: imagePath is not set; which photo is labelled?")
        photo = Path(path).parent / str(doc["imagePath"])
        try:
            rgb = read_rgb(photo)
        except LibraryError as exc:
            raise DatasetError(f"{path}: {exc}") from exc
        h, w = rgb.shape[:2]
        for key, want in (("imageWidth", w), ("imageHeight", h)):
            if key in doc and int(doc[key]) != want:
                raise DatasetError(f"{path}: {key} is {doc[key]} but {photo.name} is {w}x{h}")
        labels = PhotoLabels(path=photo, width=w, height=h, lighting=brightness(rgb))
        for j, shape in enumerate(shapes):
            where = f"{path}: shapes[{j}]"
            if not isinstance(shape, dict):
                raise DatasetError(f"{where}: a shape must be an object")
            name = str(shape.get("label", ""))
            seen[name] += 1
            if name != label:
                continue
            kind = shape.get("shape_type", "polygon")
            try:
                pts = np.asarray(shape.get("points"), dtype=np.float64).reshape(-1, 2)
            except (TypeError, ValueError) as exc:
                raise DatasetError(f"{where}: 'points' must be a list of [x, y] pairs ({exc})") from exc
            if not np.all(np.isfinite(pts)):
                raise DatasetError(f"{where}: points must be finite, got {shape.get('points')!r}")
            if kind == "polygon":
                if len(pts) < 3:
                    raise DatasetError(f"{where}: a polygon needs at least 3 points, got {len(pts)}")
                m = np.zeros((h, w), np.uint8)
                cv2.fillPoly(m, [np.round(pts - 0.5).astype(np.int32)], 1)
                if not m.any():
                    raise DatasetError(f"{where}: the polygon lies outside the {w}x{h} photo")
                mask = m.astype(bool)
                labels.instances.append(PhotoInstance(mask=mask, box_xyxy_px=_box(mask)))
            elif kind == "rectangle":
                if len(pts) < 2:
                    raise DatasetError(f"{where}: a rectangle needs 2 points, got {len(pts)}")
                x0, y0 = np.clip(pts.min(axis=0), 0, [w, h])
                x1, y1 = np.clip(pts.max(axis=0), 0, [w, h])
                if x1 - x0 < 1 or y1 - y0 < 1:
                    raise DatasetError(f"{where}: the rectangle is empty inside the {w}x{h} photo")
                labels.instances.append(
                    PhotoInstance(mask=None, box_xyxy_px=(float(x0), float(y0), float(x1), float(y1)))
                )
        photos.append(labels)
        if progress is not None:
            progress(i + 1, len(paths), Path(path).name)
    if seen[label] == 0:
        raise DatasetError(
            f"no shape is labelled {label!r} in {len(paths)} labelme file(s); labels seen: "
            + (", ".join(f"{k!r} ×{v}" for k, v in sorted(seen.items())) or "none")
        )
    return LabelmeScan(photos=photos, labels_seen=seen)


def coco_document(
    photos: Sequence[PhotoLabels], *, json_dir: Path, category: str, level: str, source: str
) -> dict[str, Any]:
    """The COCO document of the contract for ``photos`` (paths relative to ``json_dir``).

    ``level``: "mask" (RLE masks, derived skeletons and centres) or "box" (boxes only, D_r).
    A mask-level image whose instance has no mask (a labelme rectangle) is written box-level.
    """
    if level not in ("mask", "box"):
        raise DatasetError(f"annotation level must be 'mask' or 'box' for photos, got {level!r}")
    assert level in ANNOTATION_LEVELS
    images: list[dict[str, Any]] = []
    anns: list[dict[str, Any]] = []
    for i, ph in enumerate(photos):
        img_level = level if all(inst.mask is not None for inst in ph.instances) else "box"
        images.append(
            {
                "id": i + 1,
                "file_name": os.path.relpath(ph.path.resolve(), json_dir.resolve()),
                "width": ph.width,
                "height": ph.height,
                "annotation_level": img_level,
                "lighting": round(ph.lighting, 2),
                "labels": "derived-skeletons" if img_level == "mask" else "boxes",
                "source": source,
            }
        )
        for inst in ph.instances:
            x0, y0, x1, y1 = inst.box_xyxy_px
            ann: dict[str, Any] = {
                "id": len(anns) + 1,
                "image_id": i + 1,
                "category_id": 1,
                "bbox": [x0, y0, x1 - x0, y1 - y0],
                "area": float(inst.mask.sum()) if inst.mask is not None else (x1 - x0) * (y1 - y0),
                "iscrowd": 0,
            }
            if inst.mask is not None and img_level == "mask":
                skel, centre = derive_skeleton(inst.mask)
                ann["segmentation"] = rle_encode(inst.mask)
                ann["skeleton"] = [[round(float(v), 2) for v in s] for s in skel]
                ann["center_px"] = [round(centre[0], 2), round(centre[1], 2)]
                ann["skeleton_source"] = "derived"
                ann["center_source"] = "derived"
            anns.append(ann)
    return {
        "info": {"description": f"real photos ({source}), category {category!r}", "format": "nutsedge-coco"},
        "images": images,
        "annotations": anns,
        "categories": [{"id": 1, "name": category, "supercategory": "weed"}],
    }


def write_json(doc: dict[str, Any], path: Path) -> Path:
    """Write atomically (temporary file, then rename)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps(doc))
    os.replace(tmp, path)
    return path


def stratified_split(
    names: Sequence[str], lighting: Sequence[float], *, n_test: int, seed: int
) -> tuple[list[str], list[str]]:
    """(train, test) photo names: photos sorted by lighting into ``n_test`` strata of consecutive
    brightness, one test photo drawn from each (III-A.1's stratified sampling), seeded."""
    if len(names) != len(lighting):
        raise DatasetError("stratified_split: one lighting value per photo")
    if not 0 < n_test < len(names):
        raise DatasetError(f"split: --test must be between 1 and {len(names) - 1} photos, got {n_test}")
    order = [names[i] for i in np.argsort(np.asarray(lighting), kind="stable")]
    rng = np.random.default_rng(seed)
    strata = np.array_split(np.arange(len(order)), n_test)
    test = sorted(order[int(rng.choice(s))] for s in strata)
    train = sorted(n for n in names if n not in set(test))
    return train, test


def subset_document(
    doc: dict[str, Any], keep_files: set[str], *, src_dir: Path, dst_dir: Path
) -> dict[str, Any]:
    """The images of ``doc`` whose photo name (basename) is in ``keep_files``, with their
    annotations, file names rewritten relative to ``dst_dir``."""
    images = []
    ids: set[int] = set()
    for img in doc["images"]:
        if Path(img["file_name"]).name in keep_files:
            new = dict(img)
            new["file_name"] = os.path.relpath((src_dir / img["file_name"]).resolve(), dst_dir.resolve())
            images.append(new)
            ids.add(img["id"])
    anns = [a for a in doc["annotations"] if a["image_id"] in ids]
    return {**doc, "images": images, "annotations": anns}
