"""``nutsedge eval``: a model and a test set in, every metric of the paper out (III-C, IV).

The model runs through the edge's own code (``edge.inference.InferenceEngine`` for an ONNX file,
the same letterbox preprocessing, paste and skeleton decoder), so what is evaluated is what is
deployed. Labels come from a dataset of the contract in :mod:`train.coco`: boxes and skeletons
are the "human" labels B_h / S_h; where the set also has true masks and centres (synthetic
data) the review step of III-C.2 is done automatically from them, and the plant-centre error
(the spray point) is measured against the true centres.

Besides the paper's table (``train.metrics.aggregate``) the result has detection precision and
recall at box IoU ≥ 0.5 and the centre error in pixels (p50 / p95 over true plants found, and
by how each plant stands: isolated, crowded or cut by the border, :func:`plant_groups`).
"""

from __future__ import annotations

import dataclasses
import json
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from edge.inference import InferenceEngine, InferenceResult
from edge.skeleton import CentreMethod, decode_instance
from edge.targets import claimed_peaks_px, spray_point_px
from train.coco import ImageRecord, load_coco
from train.materials.library import read_rgb
from train.metrics import EvalParams, HumanPlant, ImageEval, ModelPlant, TruePlant, evaluate_image
from train.metrics.matching import box_iou_matrix
from train.metrics.table import aggregate, image_row


@dataclass(frozen=True)
class EvalResult:
    table: dict[str, Any]
    images: list[dict[str, Any]]
    evals: list[ImageEval]
    inputs: list[tuple[Path, list[HumanPlant], list[ModelPlant]]]
    """Per image, what it was evaluated on (for the review file)."""


def _human(rec: ImageRecord) -> list[HumanPlant]:
    return [HumanPlant(box_xyxy_px=inst.box_xyxy_px, skeleton_px=inst.skeleton_px) for inst in rec.instances]


def _truth(rec: ImageRecord) -> list[TruePlant] | None:
    if not rec.instances or any(inst.center_px is None for inst in rec.instances):
        return None
    return [
        TruePlant(box_xyxy_px=inst.box_xyxy_px, centre_px=inst.center_px, mask=inst.mask)
        for inst in rec.instances
    ]


def detection_counts(
    truth_boxes: np.ndarray, pred_boxes: np.ndarray, iou_min: float = 0.5
) -> tuple[int, int, int]:
    """(true positives, false positives, false negatives), one-to-one by box IoU, greedy."""
    if len(truth_boxes) == 0 or len(pred_boxes) == 0:
        return 0, len(pred_boxes), len(truth_boxes)
    iou = box_iou_matrix(truth_boxes, pred_boxes)
    tp, used_t, used_p = 0, set(), set()
    for flat in np.argsort(-iou, axis=None):
        i, j = divmod(int(flat), iou.shape[1])
        if iou[i, j] < iou_min:
            break
        if i in used_t or j in used_p:
            continue
        used_t.add(i)
        used_p.add(j)
        tp += 1
    return tp, len(pred_boxes) - tp, len(truth_boxes) - tp


CENTRE_GROUPS = ("isolated", "crowded", "cut")
"""How a true plant stands, for the centre error's breakdown (:func:`plant_groups`)."""


def plant_groups(truth_boxes_xyxy_px: np.ndarray, width_px: int, height_px: int) -> list[str]:
    """Each true plant's group: ``cut`` when its box reaches the image border (within 1 px; its
    centre may be out of view), else ``crowded`` when its box overlaps another plant's, else
    ``isolated`` (only plants of the evaluated category count: a weed beside a crop of another
    category is isolated). On the own test set (v5, the edge's spray point) the p95 is 12.7 px on the 66
    isolated plants, 46.7 on the 306 crowded and 44.2 on the 342 cut ones: one p95 over all
    plants says little about a plant standing alone."""
    b = np.asarray(truth_boxes_xyxy_px, np.float64).reshape(-1, 4)
    cut = (b[:, 0] <= 1) | (b[:, 1] <= 1) | (b[:, 2] >= width_px - 1) | (b[:, 3] >= height_px - 1)
    overlap = box_iou_matrix(b, b) > 0
    np.fill_diagonal(overlap, False)
    crowded = np.asarray(overlap.any(axis=1), bool)
    return ["cut" if c else "crowded" if o else "isolated" for c, o in zip(cut, crowded, strict=True)]


def _percentiles(errors: list[float]) -> dict[str, Any]:
    e = np.asarray(errors, np.float64)
    return {
        "n": len(errors),
        "p50": round(float(np.percentile(e, 50)), 2) if len(e) else None,
        "p95": round(float(np.percentile(e, 95)), 2) if len(e) else None,
    }


def evaluate(
    infer: Callable[[np.ndarray], InferenceResult],
    dataset_json: str | Path,
    *,
    params: EvalParams | None = None,
    limit: int = 0,
    category: str | None = None,
) -> EvalResult:
    """Run ``infer`` on every image of the set and compute the paper's metrics."""
    params = params or EvalParams()
    records = load_coco(dataset_json, category=category)
    if limit:
        records = records[:limit]
    if not records:
        raise ValueError(f"{dataset_json}: no images to evaluate")
    evals, rows = [], []
    inputs: list[tuple[Path, list[HumanPlant], list[ModelPlant]]] = []
    centre_err: list[float] = []
    centre_err_by_group: dict[str, list[float]] = {g: [] for g in CENTRE_GROUPS}
    mask_iou: list[float] = []
    derived = 0
    tp = fp = fn = 0
    t_infer = 0.0
    for rec in records:
        rgb = read_rgb(rec.path)
        t0 = time.perf_counter()
        res = infer(rgb)
        t_infer += time.perf_counter() - t0
        model = []
        boxes = [i.box_xyxy_px for i in res.instances]
        peaks_px = (
            claimed_peaks_px(boxes, res.peaks_uv_px)
            if params.centre_source == "peak"
            else [None] * len(boxes)
        )
        for inst, peak_px in zip(res.instances, peaks_px, strict=True):
            dec = decode_instance(
                inst.prob_box, params=params.decoder, offset_uv_px=inst.offset_uv_px, score=inst.score
            )
            # The held peak's blend, the head's point, or the mean of head and decoder
            # (spray_point_px's rules); the decoder's own centre otherwise.
            method: CentreMethod | None = None
            mode = params.peak_blend if params.centre_source == "peak" else params.centre_source
            if peak_px is not None:
                method = "peak"
            elif inst.centre_px is not None and (mode != "decoder" or dec.centre_px is None):
                method = "head" if mode == "model" or dec.centre_px is None else "mean"
            if method is not None:
                spray = spray_point_px(
                    inst.centre_px,
                    dec.centre_px,
                    params.centre_source,
                    peak_px,
                    params.peak_weight,
                    params.peak_blend,
                )
                dec = dataclasses.replace(dec, centre_px=spray, centre_method=method)
            model.append(
                ModelPlant(
                    box_xyxy_px=inst.box_xyxy_px,
                    score=inst.score,
                    prob=inst.prob_box,
                    prob_offset_uv_px=inst.offset_uv_px,
                    decoded=dec,
                )
            )
        truth = _truth(rec)
        nutsedge = None
        if truth is not None and all(t.mask is not None for t in truth):
            nutsedge = np.zeros((rec.height, rec.width), bool)
            for t in truth:
                assert t.mask is not None
                nutsedge |= t.mask
        derived += sum(inst.extra.get("skeleton_source") == "derived" for inst in rec.instances)
        human = _human(rec)
        inputs.append((rec.path, human, model))
        ev = evaluate_image(
            image_id=rec.image_id,
            shape_hw=(rec.height, rec.width),
            human=human,
            model=model,
            params=params,
            nutsedge_mask=nutsedge,
            truth=truth,
        )
        evals.append(ev)
        row = image_row(ev)
        tb = np.array([i.box_xyxy_px for i in rec.instances], np.float64).reshape(-1, 4)
        pb = np.array([m.box_xyxy_px for m in model], np.float64).reshape(-1, 4)
        a, b, c = detection_counts(tb, pb)
        tp, fp, fn = tp + a, fp + b, fn + c
        if truth is not None and len(pb):
            iou = box_iou_matrix(tb, pb)
            groups = plant_groups(tb, rec.width, rec.height)
            for i, t in enumerate(truth):
                j = int(np.argmax(iou[i]))
                if iou[i, j] >= 0.5 and t.mask is not None:
                    mask_iou.append(predicted_mask_iou(t.mask, model[j]))
                d = model[j].decoded
                if iou[i, j] >= 0.5 and d is not None and d.centre_px is not None and t.centre_px is not None:
                    err_px = float(np.hypot(d.centre_px[0] - t.centre_px[0], d.centre_px[1] - t.centre_px[1]))
                    centre_err.append(err_px)
                    centre_err_by_group[groups[i]].append(err_px)
        row["detections"] = len(model)
        rows.append(row)
    table = aggregate(evals, params=params)
    table["detection"] = {
        "iou_min": 0.5,
        "precision": tp / (tp + fp) if tp + fp else None,
        "recall": tp / (tp + fn) if tp + fn else None,
        "tp": tp,
        "fp": fp,
        "fn": fn,
    }
    table["centre_error_px"] = {
        **_percentiles(centre_err),
        "by_group": {g: _percentiles(v) for g, v in centre_err_by_group.items()},
    }
    table["mask_iou"] = {"n": len(mask_iou), "mean": round(float(np.mean(mask_iou)), 4) if mask_iou else None}
    if derived:
        table["labels"] = (
            f"{derived} plants have skeletons and centres derived from their masks (real photos): "
            "C_s, the S-IoU weights and the centre error are measured against derived, not labelled, ones"
        )
    table["inference_s_per_image"] = round(t_infer / len(records), 4)
    return EvalResult(table=table, images=rows, evals=evals, inputs=inputs)


def predicted_mask_iou(true_mask: np.ndarray, plant: ModelPlant, threshold: float = 0.5) -> float:
    """IoU of a true mask [H, W] and the model's P_o ≥ ``threshold`` pasted at its offset."""
    h, w = true_mask.shape
    pred = np.zeros((h, w), bool)
    u0, v0 = plant.prob_offset_uv_px
    ph, pw = plant.prob.shape
    uu0, vv0 = max(u0, 0), max(v0, 0)
    uu1, vv1 = min(u0 + pw, w), min(v0 + ph, h)
    if uu1 > uu0 and vv1 > vv0:
        pred[vv0:vv1, uu0:uu1] = plant.prob[vv0 - v0 : vv1 - v0, uu0 - u0 : uu1 - u0] >= threshold
    union = int((pred | true_mask).sum())
    return float((pred & true_mask).sum()) / union if union else 0.0


def evaluate_onnx(
    model_path: str | Path, dataset_json: str | Path, *, threads: int = 2, **kw: Any
) -> EvalResult:
    engine = InferenceEngine(model_path=model_path, threads=threads)
    return evaluate(engine.infer, dataset_json, **kw)


PAPER_TABLE_II = {
    "a": {"loss": "CE", "train": "D_r", "r_d": 3.01, "r_a": None, "r_fn": None, "r_fp": None},
    "b": {"loss": "CE", "train": "D_sb", "r_d": 22.71, "r_a": 0.943, "r_fn": 0.050, "r_fp": 0.002},
    "c": {"loss": "KL", "train": "D_sp", "r_d": 21.14, "r_a": 0.968, "r_fn": 0.007, "r_fp": 0.017},
    "d": {"loss": "KL", "train": "D_sp+D_r", "r_d": 18.91, "r_a": 0.971, "r_fn": 0.004, "r_fp": 0.044},
}


def format_table(table: dict[str, Any]) -> str:
    """A short human-readable rendering of the headline figures."""

    def f(v: Any) -> str:
        return "n/a" if v is None else (f"{v:.3f}" if isinstance(v, float) else str(v))

    det = table.get("detection", {})
    ce = table.get("centre_error_px", {})
    keys = ("r_iou_mean", "c_s_mean", "r_d", "r_a", "r_fn", "r_fp")
    lines = [
        "metric            value",
        *(f"{k:<17} {f(table.get(k))}" for k in keys),
        f"{'precision@0.5':<17} {f(det.get('precision'))}",
        f"{'recall@0.5':<17} {f(det.get('recall'))}",
        f"{'centre err p50':<17} {f(ce.get('p50'))} px (n={ce.get('n')})",
        f"{'centre err p95':<17} {f(ce.get('p95'))} px",
        *(
            f"{'  ' + g:<17} p50 {f(v.get('p50'))} / p95 {f(v.get('p95'))} px (n={v.get('n')})"
            for g, v in ce.get("by_group", {}).items()
        ),
        f"{'mask IoU':<17} {f(table.get('mask_iou', {}).get('mean'))} (n={table.get('mask_iou', {}).get('n')})",
        f"{'images':<17} {table.get('n_images')}",
    ]
    if table.get("labels"):
        lines.append(f"note: {table['labels']}")
    return "\n".join(lines)


def write_result(result: EvalResult, out_json: str | Path) -> Path:
    out = Path(out_json)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"table": result.table, "images": result.images}, indent=1))
    return out
