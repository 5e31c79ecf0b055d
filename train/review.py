"""The review step of III-C.2: the inconsistent cases R_c as a folder a person can work through.

Layout::

    review.json          {"version": 1, "classes": [...], "cases": [...]}
    crops/<image>_<case>.png   the region of each case, human box and skeleton in green, model
                         box and decoded skeleton in red

Each case records the image path, its box, which side(s) found it ("human", "model"), r_IoU,
C_s, a ``class`` field — empty until classified, then one of ``CASE_CLASSES`` — and ``auto``,
true when the class came from ground truth (synthetic data) rather than a person. A reviewer
edits only the ``class`` fields; read_review() validates the file and returns the cases, which
``train.metrics.aggregate(..., reviewed=...)`` turns into r_a, r_FP, r_FN.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, cast

import cv2
import numpy as np
import numpy.typing as npt

from train.metrics.image_eval import (
    CASE_CLASSES,
    Case,
    CaseClass,
    HumanPlant,
    ImageEval,
    ModelPlant,
    jsonable,
)

REVIEW_VERSION = 1
REVIEW_FILE = "review.json"
CROP_MARGIN_PX = 24
HUMAN_BGR = (0, 200, 0)
MODEL_BGR = (0, 0, 255)

Box = tuple[float, float, float, float]


class ReviewError(ValueError):
    """A review folder is missing, malformed or holds a class the metrics do not know."""


@dataclass(frozen=True, kw_only=True)
class ReviewInput:
    """A case with what its crop shows. image: BGR uint8 [H, W, 3], read from image_path if None."""

    case: Case
    image_path: Path
    image: npt.NDArray[np.uint8] | None = None
    human_box_xyxy_px: Box | None = None
    human_skeleton_px: npt.NDArray[np.float32] = field(default_factory=lambda: np.zeros((0, 4), np.float32))
    model_box_xyxy_px: Box | None = None
    model_skeleton_uv_px: npt.NDArray[np.float32] = field(
        default_factory=lambda: np.zeros((0, 2), np.float32)
    )


def review_inputs(
    ev: ImageEval,
    *,
    image_path: Path,
    human: Sequence[HumanPlant],
    model: Sequence[ModelPlant],
    image: npt.NDArray[np.uint8] | None = None,
) -> list[ReviewInput]:
    """The ReviewInputs of one evaluated image's cases (the same human/model lists it was fed)."""
    out = []
    for c in ev.cases:
        hp = human[c.human_index] if c.human_index is not None else None
        mp = model[c.model_index] if c.model_index is not None else None
        dec = ev.decoded[c.model_index] if c.model_index is not None and ev.decoded else None
        out.append(
            ReviewInput(
                case=c,
                image_path=image_path,
                image=image,
                human_box_xyxy_px=hp.box_xyxy_px if hp else None,
                human_skeleton_px=hp.skeleton_px if hp else np.zeros((0, 4), np.float32),
                model_box_xyxy_px=mp.box_xyxy_px if mp else None,
                model_skeleton_uv_px=dec.skeleton_uv_px if dec else np.zeros((0, 2), np.float32),
            )
        )
    return out


def _crop_name(case: Case) -> str:
    return f"crops/{case.image_id:06d}_{case.case_index:04d}.png"


def _draw_crop(item: ReviewInput, image: npt.NDArray[np.uint8]) -> npt.NDArray[np.uint8]:
    h, w = image.shape[:2]
    x0, y0, x1, y1 = item.case.box_xyxy_px
    cx0, cy0 = max(math.floor(x0) - CROP_MARGIN_PX, 0), max(math.floor(y0) - CROP_MARGIN_PX, 0)
    cx1, cy1 = min(math.ceil(x1) + CROP_MARGIN_PX, w), min(math.ceil(y1) + CROP_MARGIN_PX, h)
    crop = np.ascontiguousarray(image[cy0:cy1, cx0:cx1].copy())
    if crop.size == 0:
        return np.zeros((1, 1, 3), dtype=np.uint8)
    off = np.array([cx0, cy0], dtype=np.float64)

    def pt(xy: npt.NDArray[np.float64]) -> tuple[int, int]:
        q = np.asarray(xy, dtype=np.float64) - off
        return (round(q[0]), round(q[1]))

    for box, colour in ((item.human_box_xyxy_px, HUMAN_BGR), (item.model_box_xyxy_px, MODEL_BGR)):
        if box is not None:
            cv2.rectangle(crop, pt(np.array(box[:2])), pt(np.array(box[2:])), colour, 1)
    for seg in np.asarray(item.human_skeleton_px, dtype=np.float64).reshape(-1, 4):
        cv2.line(crop, pt(seg[:2]), pt(seg[2:]), HUMAN_BGR, 1, cv2.LINE_AA)
    uv = np.floor(np.asarray(item.model_skeleton_uv_px, dtype=np.float64).reshape(-1, 2) - off).astype(
        np.int64
    )
    ok = (uv[:, 0] >= 0) & (uv[:, 1] >= 0) & (uv[:, 0] < crop.shape[1]) & (uv[:, 1] < crop.shape[0])
    crop[uv[ok, 1], uv[ok, 0]] = MODEL_BGR
    return crop


def write_review(folder: str | Path, items: Sequence[ReviewInput]) -> Path:
    """Write review.json and one PNG crop per case into ``folder``; returns the JSON's path."""
    root = Path(folder)
    (root / "crops").mkdir(parents=True, exist_ok=True)
    images: dict[Path, npt.NDArray[np.uint8]] = {}
    records = []
    for item in items:
        image = item.image
        if image is None:
            if item.image_path not in images:
                loaded = cv2.imread(str(item.image_path), cv2.IMREAD_COLOR)
                if loaded is None:
                    raise ReviewError(
                        f"{item.image_path}: cannot read the image for case {item.case.case_index}"
                    )
                images[item.image_path] = np.asarray(loaded, dtype=np.uint8)
            image = images[item.image_path]
        crop_rel = _crop_name(item.case)
        if not cv2.imwrite(str(root / crop_rel), _draw_crop(item, image)):
            raise ReviewError(f"{root / crop_rel}: could not write the crop")
        c = item.case
        records.append(
            {
                "image_id": c.image_id,
                "case_index": c.case_index,
                "image_path": str(item.image_path),
                "box_xyxy_px": list(c.box_xyxy_px),
                "human_box_xyxy_px": list(item.human_box_xyxy_px) if item.human_box_xyxy_px else None,
                "model_box_xyxy_px": list(item.model_box_xyxy_px) if item.model_box_xyxy_px else None,
                "human_index": c.human_index,
                "model_index": c.model_index,
                "sides": list(c.sides),
                "r_iou": c.r_iou,
                "c_s": c.c_s,
                "class": c.label_class,
                "auto": c.auto,
                "crop": crop_rel,
            }
        )
    doc = {
        "version": REVIEW_VERSION,
        "classes": list(CASE_CLASSES),
        "help": "Set each case's 'class' to one of 'classes' after looking at its crop "
        "(green: human label, red: model). B_o_FP: the model's box holds no nutsedge; B_o_FN: a "
        "nutsedge the model missed or got wrong; B_h_FN: a nutsedge the label missed or got wrong; "
        "B_h_FP: the label's box holds no nutsedge.",
        "cases": records,
    }
    path = root / REVIEW_FILE
    path.write_text(json.dumps(jsonable(doc), indent=1))
    return path


def _float(v: Any) -> float:
    return math.nan if v is None else float(v)


def read_review(folder: str | Path, *, require_classified: bool = True) -> list[Case]:
    """Read a review folder back: its cases with their classes, validated.

    Raises ReviewError naming the case for a missing file or field, an unknown class, a missing
    crop, or (with require_classified) any case whose class is still empty.
    """
    root = Path(folder)
    path = root / REVIEW_FILE
    try:
        doc = json.loads(path.read_text())
    except FileNotFoundError as exc:
        raise ReviewError(f"{path}: no review file; write one with write_review()") from exc
    except json.JSONDecodeError as exc:
        raise ReviewError(f"{path}: not JSON ({exc}); was it edited by hand?") from exc
    if (
        not isinstance(doc, dict)
        or doc.get("version") != REVIEW_VERSION
        or not isinstance(doc.get("cases"), list)
    ):
        raise ReviewError(f"{path}: expected a version {REVIEW_VERSION} review with a 'cases' list")
    cases = []
    unclassified = []
    for n, rec in enumerate(doc["cases"]):
        where = f"{path}: cases[{n}]"
        try:
            cls = str(rec.get("class") or "")
            case = Case(
                image_id=int(rec["image_id"]),
                case_index=int(rec["case_index"]),
                sides=tuple(str(s) for s in rec["sides"]),
                human_index=None if rec.get("human_index") is None else int(rec["human_index"]),
                model_index=None if rec.get("model_index") is None else int(rec["model_index"]),
                box_xyxy_px=cast(Box, tuple(float(v) for v in rec["box_xyxy_px"])),
                r_iou=_float(rec.get("r_iou")),
                c_s=_float(rec.get("c_s")),
                label_class=cast(CaseClass, cls),
                auto=bool(rec.get("auto", False)),
            )
            crop = root / str(rec["crop"])
        except (KeyError, TypeError, ValueError, AttributeError) as exc:
            raise ReviewError(f"{where}: malformed case ({exc!r})") from exc
        if cls and cls not in CASE_CLASSES:
            raise ReviewError(f"{where}: unknown class {cls!r}; use one of {', '.join(CASE_CLASSES)}")
        if not set(case.sides) <= {"human", "model"} or not case.sides:
            raise ReviewError(
                f"{where}: sides must be a non-empty subset of ['human', 'model'], got {case.sides}"
            )
        if len(case.box_xyxy_px) != 4:
            raise ReviewError(f"{where}: box_xyxy_px needs 4 numbers")
        if not crop.is_file():
            raise ReviewError(f"{where}: crop {crop} is missing; was the folder moved without crops/?")
        if not cls:
            unclassified.append(n)
        cases.append(case)
    if require_classified and unclassified:
        shown = ", ".join(str(i) for i in unclassified[:10])
        raise ReviewError(f"{path}: {len(unclassified)} case(s) not classified yet (cases[{shown}]...)")
    return cases
