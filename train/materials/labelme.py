"""Import labelme JSON annotations of real photos (paper IV-A: labels made with labelme).

Shapes: ``polygon`` = a nutsedge template T; ``line`` / ``linestrip`` = skeleton segments S
(a linestrip of n points is n-1 segments); ``rectangle`` = a box. Several plants per photo:
a skeleton or box belongs to the polygon with the same ``group_id`` when one is set, else to
the polygon that contains its midpoint (skeleton) or centre (box). Boxes that belong to no
polygon are box-level labels (the raw set D_r); :func:`labelme_boxes` returns them.
Labels: polygons carry labelme's ``label``; :func:`import_labelme` takes the plants of one label
(and says which labels it saw). A coarse polygon can be refined to its plant (``refine``,
train/materials/refine.py) and background patches cut from the photos outside the plants.
Every problem names the file and the shape index.
"""

from __future__ import annotations

import base64
import json
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt

from train.materials.library import LibraryError, Template, read_rgb
from train.materials.masks import background_patches, derive_skeleton
from train.materials.refine import Refinement, refine_to_plant, surrounding_ring

SHAPE_TYPES = ("polygon", "line", "linestrip", "rectangle", "point", "circle")


@dataclass(frozen=True)
class LabelmePlant:
    polygon_px: npt.NDArray[np.float32]
    skeleton_px: npt.NDArray[np.float32]
    box_xyxy_px: tuple[float, float, float, float] | None
    label: str = ""


@dataclass(frozen=True)
class LabelmeFile:
    path: Path
    image_rgb: npt.NDArray[np.uint8]
    plants: tuple[LabelmePlant, ...]
    loose_boxes: tuple[tuple[float, float, float, float], ...]


def _points(shape: dict[str, Any], where: str, at_least: int) -> npt.NDArray[np.float32]:
    pts = shape.get("points")
    try:
        arr = np.asarray(pts, dtype=np.float32)
    except (TypeError, ValueError) as exc:
        raise LibraryError(f"{where}: 'points' must be a list of [x, y] pairs ({exc})") from exc
    if arr.ndim != 2 or arr.shape[1] != 2 or len(arr) < at_least or not np.all(np.isfinite(arr)):
        raise LibraryError(f"{where}: needs at least {at_least} finite [x, y] points, got {pts!r}")
    return arr


def labelme_paths(inputs: list[str]) -> list[Path]:
    """The labelme JSON files named: files as given, folders' ``*.json`` sorted; none is an error."""
    paths: list[Path] = []
    for p in map(Path, inputs):
        paths.extend(sorted(p.glob("*.json")) if p.is_dir() else [p])
    if not paths:
        raise LibraryError(f"no labelme .json files in {inputs}")
    return paths


def _inside(polygon: npt.NDArray[np.float32], point: tuple[float, float]) -> bool:
    return cv2.pointPolygonTest(polygon.reshape(-1, 1, 2), point, False) >= 0


def _load_image(path: Path, doc: dict[str, Any]) -> npt.NDArray[np.uint8]:
    if doc.get("imageData"):
        try:
            buf = np.frombuffer(base64.b64decode(doc["imageData"]), np.uint8)
        except (ValueError, TypeError) as exc:
            raise LibraryError(f"{path}: imageData is not base64 ({exc})") from exc
        img = cv2.imdecode(buf, cv2.IMREAD_COLOR)
        if img is None:
            raise LibraryError(f"{path}: imageData does not decode to an image")
        return np.asarray(cv2.cvtColor(img, cv2.COLOR_BGR2RGB), dtype=np.uint8)
    if not doc.get("imagePath"):
        raise LibraryError(f"{path}: neither imageData nor imagePath is set; which photo is labelled?")
    img_path = path.parent / str(doc["imagePath"])
    if not img_path.exists():
        raise LibraryError(f"{path}: imagePath {doc['imagePath']!r} not found (looked at {img_path})")
    return read_rgb(img_path)


def read_labelme_doc(path: Path) -> tuple[dict[str, Any], list[Any]]:
    """A labelme JSON document and its ``shapes`` list; LibraryError naming the file otherwise."""
    try:
        doc = json.loads(path.read_text())
    except FileNotFoundError as exc:
        raise LibraryError(f"{path}: no such labelme file") from exc
    except json.JSONDecodeError as exc:
        raise LibraryError(f"{path}: not JSON ({exc})") from exc
    shapes = doc.get("shapes") if isinstance(doc, dict) else None
    if not isinstance(shapes, list):
        raise LibraryError(f"{path}: missing list 'shapes'; is this a labelme file?")
    return doc, shapes


def read_labelme(path: str | Path) -> LabelmeFile:
    """Parse one labelme JSON file into plants (polygon + skeleton + box) and loose boxes."""
    path = Path(path)
    doc, shapes = read_labelme_doc(path)
    image = _load_image(path, doc)
    polys: list[tuple[Any, npt.NDArray[np.float32]]] = []
    poly_labels: list[str] = []
    lines: list[tuple[Any, npt.NDArray[np.float32], str]] = []
    rects: list[tuple[Any, tuple[float, float, float, float], str]] = []
    for i, shape in enumerate(shapes):
        where = f"{path}: shapes[{i}]"
        if not isinstance(shape, dict):
            raise LibraryError(f"{where}: a shape must be an object")
        kind = shape.get("shape_type", "polygon")
        if kind not in SHAPE_TYPES:
            raise LibraryError(f"{where}: shape_type {kind!r} is not one of {SHAPE_TYPES}")
        gid = shape.get("group_id")
        if kind == "polygon":
            polys.append((gid, _points(shape, where, 3)))
            poly_labels.append(str(shape.get("label", "")))
        elif kind in ("line", "linestrip"):
            pts = _points(shape, where, 2)
            segs = np.concatenate([pts[:-1], pts[1:]], axis=1)
            lines.append((gid, segs, where))
        elif kind == "rectangle":
            pts = _points(shape, where, 2)
            x0, y0 = pts.min(axis=0)
            x1, y1 = pts.max(axis=0)
            rects.append((gid, (float(x0), float(y0), float(x1), float(y1)), where))
    skel: list[list[npt.NDArray[np.float32]]] = [[] for _ in polys]
    boxes: list[tuple[float, float, float, float] | None] = [None for _ in polys]
    for gid, segs, where in lines:
        owner = _owner(polys, gid, (float(segs[:, [0, 2]].mean()), float(segs[:, [1, 3]].mean())))
        if owner is None:
            raise LibraryError(
                f"{where}: this skeleton line lies in no polygon (and no polygon has its group_id)"
            )
        skel[owner].append(segs)
    loose = []
    for gid, box, _where in rects:
        owner = _owner(polys, gid, ((box[0] + box[2]) / 2, (box[1] + box[3]) / 2))
        if owner is None:
            loose.append(box)
        else:
            boxes[owner] = box
    plants = tuple(
        LabelmePlant(
            polygon_px=poly,
            skeleton_px=np.concatenate(s, axis=0) if s else np.zeros((0, 4), np.float32),
            box_xyxy_px=b,
            label=lab,
        )
        for (_, poly), s, b, lab in zip(polys, skel, boxes, poly_labels, strict=True)
    )
    return LabelmeFile(path=path, image_rgb=image, plants=plants, loose_boxes=tuple(loose))


def _owner(
    polys: list[tuple[Any, npt.NDArray[np.float32]]], gid: Any, point: tuple[float, float]
) -> int | None:
    if gid is not None:
        for k, (pg, _) in enumerate(polys):
            if pg == gid:
                return k
    for k, (_, poly) in enumerate(polys):
        if _inside(poly, point):
            return k
    return None


def template_from_polygon(
    image_rgb: npt.NDArray[np.uint8],
    polygon_px: npt.NDArray[np.float32],
    skeleton_px: npt.NDArray[np.float32],
    *,
    template_id: str,
    source: str,
    skeleton_source: str = "labelled",
    margin_px: int = 2,
    refine: bool = False,
) -> tuple[Template, Refinement | None]:
    """Cut a template out of a photo: the crop of the polygon's box, alpha = polygon fill, or with
    ``refine`` the plant's pixels inside it (train/materials/refine.py), and the refinement report."""
    h, w = image_rgb.shape[:2]
    x0 = max(int(np.floor(polygon_px[:, 0].min())) - margin_px, 0)
    y0 = max(int(np.floor(polygon_px[:, 1].min())) - margin_px, 0)
    x1 = min(int(np.ceil(polygon_px[:, 0].max())) + margin_px + 1, w)
    y1 = min(int(np.ceil(polygon_px[:, 1].max())) + margin_px + 1, h)
    if x1 <= x0 or y1 <= y0:
        raise LibraryError(f"{source}: polygon lies outside the {w}x{h} image")
    poly = polygon_px - np.array([x0, y0], np.float32)
    alpha = np.zeros((y1 - y0, x1 - x0), np.uint8)
    cv2.fillPoly(alpha, [np.round((poly - 0.5) * 16).astype(np.int32)], 255, cv2.LINE_AA, shift=4)
    report = None
    if refine:
        plant, report = _refine_in_context(image_rgb, polygon_px, (x0, y0, x1, y1))
        if report.method != "polygon":
            alpha = np.where(plant, alpha, 0).astype(np.uint8)
    rgba = np.dstack([image_rgb[y0:y1, x0:x1], alpha])
    if len(skeleton_px):
        seg = skeleton_px - np.array([x0, y0, x0, y0], np.float32)
        centre = _meeting_point(seg)
    else:  # nobody drew the midribs: derive them from the polygon's mask, and say so
        seg, centre = derive_skeleton(alpha > 127)
        skeleton_source = "derived"
    template = Template(
        template_id=template_id,
        rgba=np.ascontiguousarray(rgba),
        polygon_px=poly.astype(np.float32),
        skeleton_px=np.asarray(seg, np.float32).reshape(-1, 4),
        center_px=centre,
        skeleton_source=skeleton_source,
        source=source,
    )
    return template, report


def _refine_in_context(
    image_rgb: npt.NDArray[np.uint8], polygon_px: npt.NDArray[np.float32], crop: tuple[int, int, int, int]
) -> tuple[npt.NDArray[np.bool_], Refinement]:
    """Refine the polygon in a window that also holds the ground around it; returns the plant mask
    cropped to ``crop`` (x0, y0, x1, y1) and the report."""
    h, w = image_rgb.shape[:2]
    pad = 12
    x0, y0, x1, y1 = crop
    wx0, wy0, wx1, wy1 = max(x0 - pad, 0), max(y0 - pad, 0), min(x1 + pad, w), min(y1 + pad, h)
    inside = np.zeros((wy1 - wy0, wx1 - wx0), np.uint8)
    cv2.fillPoly(inside, [np.round(polygon_px - 0.5 - np.array([wx0, wy0])).astype(np.int32)], 1)
    mask, report = refine_to_plant(image_rgb[wy0:wy1, wx0:wx1], inside > 0, surrounding_ring(inside > 0))
    return mask[y0 - wy0 : y1 - wy0, x0 - wx0 : x1 - wx0], report


def _meeting_point(segments_px: npt.NDArray[np.float32]) -> tuple[float, float]:
    """Where the leaves meet: the mean of the endpoint cluster with the most members within
    8 px (a labelled skeleton starts each leaf at the centre)."""
    ends = segments_px.reshape(-1, 2)
    d = np.linalg.norm(ends[:, None, :] - ends[None, :, :], axis=-1)
    k = int(np.argmax((d < 8.0).sum(axis=1)))
    near = ends[d[k] < 8.0]
    return (float(near[:, 0].mean()), float(near[:, 1].mean()))


@dataclass
class LabelmeImport:
    templates: list[Template]
    files: list[LabelmeFile]
    refinements: dict[str, dict[str, float | int | str]]
    """Per template id, what the polygon refinement did (empty without refinement)."""
    labels_seen: Counter[str]
    backgrounds: list[npt.NDArray[np.uint8]]
    background_ids: list[str]


def import_labelme(
    paths: list[Path],
    *,
    id_prefix: str = "lm",
    label: str | None = None,
    refine: bool = False,
    patches_per_image: int = 0,
    patch_px: int = 160,
    seed: int = 0,
) -> LabelmeImport:
    """Templates from the polygons labelled ``label`` (every polygon when None and the files use
    one label at most; several labels and no choice is an error listing them), skeleton_source
    "labelled" where labelled. ``refine`` cuts each polygon down to its plant; ``patches_per_image``
    background patches are cut from each photo outside every polygon of ``label`` (8 px margin)."""
    files = [read_labelme(p) for p in paths]
    seen: Counter[str] = Counter(pl.label for f in files for pl in f.plants)
    if label is None and len(seen) > 1:
        raise LibraryError(
            "the labelme files label polygons "
            + ", ".join(f"{k!r} ×{v}" for k, v in sorted(seen.items()))
            + "; choose the plants to import with --label NAME"
        )
    if label is not None and seen[label] == 0:
        raise LibraryError(
            f"no polygon is labelled {label!r}; labels seen: "
            + (", ".join(f"{k!r} ×{v}" for k, v in sorted(seen.items())) or "none")
        )
    rng = np.random.default_rng(seed)
    out = LabelmeImport(
        templates=[], files=files, refinements={}, labels_seen=seen, backgrounds=[], background_ids=[]
    )
    for path, f in zip(paths, files, strict=True):
        taken = np.zeros(f.image_rgb.shape[:2], np.uint8)
        for k, plant in enumerate(f.plants):
            if label is not None and plant.label != label:
                continue
            cv2.fillPoly(taken, [np.round(plant.polygon_px - 0.5).astype(np.int32)], 1)
            t, report = template_from_polygon(
                f.image_rgb,
                plant.polygon_px,
                plant.skeleton_px,
                template_id=f"{id_prefix}{len(out.templates):04d}",
                source=f"{path.name}#{k}",
                skeleton_source="labelled" if len(plant.skeleton_px) else "derived",
                refine=refine,
            )
            out.templates.append(t)
            if report is not None:
                out.refinements[t.template_id] = report.to_json()
        if patches_per_image:
            for j, patch in enumerate(
                background_patches(
                    f.image_rgb,
                    taken,
                    background_class=0,
                    patch_px=patch_px,
                    max_patches=patches_per_image,
                    rng=rng,
                    margin_px=8,
                )
            ):
                out.backgrounds.append(patch)
                out.background_ids.append(f"{path.stem}_bg{j}")
    return out
