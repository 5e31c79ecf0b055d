"""Per-image evaluation, paper III-C and IV: pair B_h with B_o, score each pair (r_IoU, C_s),
split R_a / R_c, and collect what the table needs. This is the API an eval command feeds.

Per image the caller gives the human labels (boxes B_h + skeletons S_h), the model outputs
(boxes B_o, scores, and each instance's P_o pasted at box or frame resolution with its offset),
optionally the decoded skeletons (else they are decoded here with the edge's decoder, so what is
evaluated is what is deployed) and, on synthetic data, the ground truth.

r_IoU of a pair: I_S from the human plant's own P_S (eq. (3), over B_h), I_o from the model
instance's own P_o, both thresholded at t (eq. (7)) and compared over the union of the two
regions (eq. (8)); a per-instance comparison, so a neighbour's map does not count.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Any, Literal

import numpy as np
import numpy.typing as npt

from edge.config_schema import CentreSource, PeakBlend
from edge.skeleton import DecodedPlant, DecoderParams, decode_instance
from train.metrics.matching import DEFAULT_MATCH_IOU, box_iou_matrix, match_boxes
from train.metrics.rates import DensityCounts, Weighted, density_counts, size_weighted
from train.metrics.region import DEFAULT_T, paste, region_iou, threshold_region
from train.metrics.skeleton_similarity import (
    DEFAULT_D_PX,
    mask_pixels,
    rasterise_segments,
    skeleton_similarity,
)
from train.synth.nspm import DEFAULT_SIGMA_PX, nspm_box, nspm_image

FloatArray = npt.NDArray[np.float32]
Box = tuple[float, float, float, float]
CaseClass = Literal["", "B_o_FP", "B_o_FN", "B_h_FN", "B_h_FP"]
CASE_CLASSES: tuple[str, ...] = ("B_o_FP", "B_o_FN", "B_h_FN", "B_h_FP")
"""Review classes (III-C.2): B_o_FP a model box that is no nutsedge; B_o_FN a nutsedge the model
missed or got wrong; B_h_FN a nutsedge the human label missed or got wrong. B_h_FP is this
project's addition: a human box with no nutsedge in it, which belongs to none of the paper's
sets (it is left out of N_d); the paper assumes every human box holds a plant."""


@dataclass(frozen=True, kw_only=True)
class HumanPlant:
    """One label: box B_h (x0, y0, x1, y1) px and skeleton S_h, float [K, 4] segments px."""

    box_xyxy_px: Box
    skeleton_px: FloatArray = field(default_factory=lambda: np.zeros((0, 4), np.float32))


@dataclass(frozen=True, kw_only=True)
class ModelPlant:
    """One detection: box B_o, score, P_o (float [h, w]) whose top-left pixel is prob_offset_uv_px
    in the frame (a frame-sized map has offset (0, 0)), and optionally its decoded skeleton."""

    box_xyxy_px: Box
    score: float
    prob: FloatArray
    prob_offset_uv_px: tuple[int, int] = (0, 0)
    decoded: DecodedPlant | None = None


@dataclass(frozen=True, kw_only=True)
class TruePlant:
    """Ground truth of synthetic data: box, and where known the centre (u, v) px and mask [H, W]."""

    box_xyxy_px: Box
    centre_px: tuple[float, float] | None = None
    mask: npt.NDArray[np.bool_] | None = None


@dataclass(frozen=True, kw_only=True)
class EvalParams:
    """t (eq. (7)), d (eq. (10)), the R_a thresholds of III-C.2 (r_IoU >= 0.5 or C_s >= 0.7), σ of
    the human P_S (eq. (3)), the box pairing IoU, and the truth-matching rules of auto-review."""

    t: float = DEFAULT_T
    d_px: float = DEFAULT_D_PX
    r_iou_min: float = 0.5
    c_s_min: float = 0.7
    sigma_px: float = DEFAULT_SIGMA_PX
    match_iou: float = DEFAULT_MATCH_IOU
    truth_iou: float = 0.5
    truth_centre_px: float = 15.0
    decoder: DecoderParams = field(default_factory=DecoderParams)
    centre_source: CentreSource = "mean"
    """Which centre a model with a centre head is scored by: the mean of head and decoder, the
    head's ("model"), the decoder's, or the edge's default spray point ("peak": ``peak_weight``
    of the way from ``peak_blend``'s point to the centre-map peak the detection holds)."""
    peak_weight: float = 0.75
    peak_blend: PeakBlend = "model"


@dataclass(frozen=True, kw_only=True)
class PairRow:
    """One plant location: a matched pair, or a human / model box alone (index None on the other
    side). r_iou, c_s: eq. (8), (10) (NaN where undefined, e.g. a model box alone); c_s_reverse:
    C_s with S_o and S_h swapped; skeleton_px: |S_h| (0 without a human box)."""

    human_index: int | None
    model_index: int | None
    box_iou: float
    r_iou: float
    c_s: float
    c_s_reverse: float
    skeleton_px: int
    consistent: bool


@dataclass(frozen=True, kw_only=True)
class Case:
    """One element of R_c (III-C.2): a pair that disagrees, or a box only one side found."""

    image_id: int
    case_index: int
    sides: tuple[str, ...]
    human_index: int | None
    model_index: int | None
    box_xyxy_px: Box
    r_iou: float
    c_s: float
    label_class: CaseClass = ""
    auto: bool = False


@dataclass(frozen=True, kw_only=True)
class ImageEval:
    image_id: int
    shape_hw: tuple[int, int]
    rows: tuple[PairRow, ...]
    cases: tuple[Case, ...]
    s_iou: Weighted
    c_ss: Weighted
    density: DensityCounts
    decoded: tuple[DecodedPlant, ...] = ()
    """S_o of every model plant, in model order (what the review crops draw)."""

    @property
    def n_consistent(self) -> int:
        return sum(r.consistent for r in self.rows)


def _int_box(box: Box, shape_hw: tuple[int, int]) -> tuple[int, int, int, int]:
    h, w = shape_hw
    x0, y0 = max(math.floor(box[0]), 0), max(math.floor(box[1]), 0)
    return (x0, y0, max(min(math.ceil(box[2]), w), x0), max(min(math.ceil(box[3]), h), y0))


def _union_box(a: Box | None, b: Box | None) -> Box:
    boxes = [x for x in (a, b) if x is not None]
    return (
        min(x[0] for x in boxes),
        min(x[1] for x in boxes),
        max(x[2] for x in boxes),
        max(x[3] for x in boxes),
    )


def _pair_scores(
    human: HumanPlant, model: ModelPlant, decoded: DecodedPlant, shape_hw: tuple[int, int], params: EvalParams
) -> tuple[float, float, float]:
    """(r_IoU, C_s, C_s reversed) of one human/model pair."""
    hb = _int_box(human.box_xyxy_px, shape_hw)
    p_s = nspm_box(human.skeleton_px, hb, params.sigma_px)
    oh, ow = np.asarray(model.prob).shape[:2]
    ou, ov = model.prob_offset_uv_px
    region = (min(hb[0], ou), min(hb[1], ov), max(hb[2], ou + ow), max(hb[3], ov + oh))
    r = region_iou(paste(p_s, hb[:2], region), paste(model.prob, (ou, ov), region), params.t)
    s_o = mask_pixels(decoded.skeleton_mask, decoded.offset_uv_px)
    s_h = rasterise_segments(human.skeleton_px)
    return (
        r,
        skeleton_similarity(s_o, s_h, params.d_px),
        skeleton_similarity(s_h, s_o, params.d_px),
    )


def evaluate_image(
    *,
    image_id: int,
    shape_hw: tuple[int, int],
    human: Sequence[HumanPlant],
    model: Sequence[ModelPlant],
    params: EvalParams = EvalParams(),
    nutsedge_mask: npt.NDArray[np.bool_] | None = None,
    truth: Sequence[TruePlant] | None = None,
) -> ImageEval:
    """Evaluate one image. nutsedge_mask (bool [H, W]) gives r_d's nutsedge pixels; without it
    they are I_S of the labels (eq. (4) thresholded at t). With ``truth`` every case of R_c is
    classified automatically (``auto`` True); without, cases are left for review ("")."""
    decoded = [
        m.decoded
        if m.decoded is not None
        else decode_instance(m.prob, params=params.decoder, offset_uv_px=m.prob_offset_uv_px, score=m.score)
        for m in model
    ]
    boxes_h = np.array([h.box_xyxy_px for h in human], dtype=np.float64).reshape(-1, 4)
    boxes_o = np.array([m.box_xyxy_px for m in model], dtype=np.float64).reshape(-1, 4)
    iou = box_iou_matrix(boxes_h, boxes_o)
    pairs = match_boxes(boxes_h, boxes_o, np.array([m.score for m in model]), params.match_iou)
    matched_h = {i: j for i, j in pairs}
    matched_o = {j for _, j in pairs}
    rows: list[PairRow] = []
    for i, hp in enumerate(human):
        size = len(rasterise_segments(hp.skeleton_px))
        if i in matched_h:
            j = matched_h[i]
            r, c, c_rev = _pair_scores(hp, model[j], decoded[j], shape_hw, params)
            ok = (r >= params.r_iou_min) or (c >= params.c_s_min)  # NaN compares False
            rows.append(
                PairRow(
                    human_index=i,
                    model_index=j,
                    box_iou=float(iou[i, j]),
                    r_iou=r,
                    c_s=c,
                    c_s_reverse=c_rev,
                    skeleton_px=size,
                    consistent=bool(ok),
                )
            )
        else:
            zero = 0.0 if size > 0 else math.nan
            rows.append(
                PairRow(
                    human_index=i,
                    model_index=None,
                    box_iou=0.0,
                    r_iou=zero,
                    c_s=zero,
                    c_s_reverse=math.nan,
                    skeleton_px=size,
                    consistent=False,
                )
            )
    for j in range(len(model)):
        if j not in matched_o:
            rows.append(
                PairRow(
                    human_index=None,
                    model_index=j,
                    box_iou=0.0,
                    r_iou=math.nan,
                    c_s=math.nan,
                    c_s_reverse=math.nan,
                    skeleton_px=0,
                    consistent=False,
                )
            )
    cases: list[Case] = []
    for row in rows:
        if row.consistent:
            continue
        hb = human[row.human_index].box_xyxy_px if row.human_index is not None else None
        ob = model[row.model_index].box_xyxy_px if row.model_index is not None else None
        sides = tuple(s for s, b in (("human", hb), ("model", ob)) if b is not None)
        cases.append(
            Case(
                image_id=image_id,
                case_index=len(cases),
                sides=sides,
                human_index=row.human_index,
                model_index=row.model_index,
                box_xyxy_px=_union_box(hb, ob),
                r_iou=row.r_iou,
                c_s=row.c_s,
            )
        )
    if truth is not None:
        cases = [auto_classify(c, human, model, decoded, truth, params) for c in cases]
    labelled = [r for r in rows if r.human_index is not None and r.skeleton_px > 0]
    sizes = np.array([r.skeleton_px for r in labelled], dtype=np.float64)
    if nutsedge_mask is None:
        skeletons = [h.skeleton_px for h in human]
        nutsedge_mask = threshold_region(nspm_image(skeletons, boxes_h, shape_hw, params.sigma_px), params.t)
    return ImageEval(
        image_id=image_id,
        shape_hw=shape_hw,
        rows=tuple(rows),
        cases=tuple(cases),
        s_iou=size_weighted(np.array([r.r_iou for r in labelled]), sizes),
        c_ss=size_weighted(np.array([r.c_s for r in labelled]), sizes),
        density=density_counts(nutsedge_mask, boxes_o),
        decoded=tuple(decoded),
    )


def _true_index(box: Box, truth: Sequence[TruePlant], min_iou: float) -> int | None:
    if not truth:
        return None
    iou = box_iou_matrix(np.array([box]), np.array([t.box_xyxy_px for t in truth]))[0]
    k = int(np.argmax(iou))
    return k if iou[k] >= min_iou else None


def _model_is_true(decoded: DecodedPlant, box: Box, truth: Sequence[TruePlant], params: EvalParams) -> bool:
    """A model box is a real plant when its decoded centre lies within truth_centre_px of a true
    centre (the spray target hits), or, where centres are unknown, its box IoU >= truth_iou."""
    centres = [t.centre_px for t in truth if t.centre_px is not None]
    if decoded.centre_px is not None and centres:
        d = np.hypot(*(np.array(centres) - np.array(decoded.centre_px)).T)
        return float(d.min()) <= params.truth_centre_px
    return _true_index(box, truth, params.truth_iou) is not None


def auto_classify(
    case: Case,
    human: Sequence[HumanPlant],
    model: Sequence[ModelPlant],
    decoded: Sequence[DecodedPlant],
    truth: Sequence[TruePlant],
    params: EvalParams = EvalParams(),
) -> Case:
    """Classify a case of R_c from ground truth (III-C.2 done by the truth instead of a person).

    A human box is right when it overlaps a true box with IoU >= truth_iou; a model box as in
    _model_is_true. Pair: model right and human wrong -> B_h_FN; otherwise model wrong or both
    right but disagreeing -> B_o_FN when the human is right, B_o_FP when neither is. Human box
    alone: B_o_FN if right, B_h_FP if not. Model box alone: B_h_FN if right, B_o_FP if not.
    """
    h_ok = (
        case.human_index is not None
        and _true_index(human[case.human_index].box_xyxy_px, truth, params.truth_iou) is not None
    )
    o_ok = case.model_index is not None and _model_is_true(
        decoded[case.model_index], model[case.model_index].box_xyxy_px, truth, params
    )
    cls: CaseClass
    if case.human_index is not None and case.model_index is not None:
        cls = "B_h_FN" if (o_ok and not h_ok) else ("B_o_FN" if h_ok else "B_o_FP")
    elif case.human_index is not None:
        cls = "B_o_FN" if h_ok else "B_h_FP"
    else:
        cls = "B_h_FN" if o_ok else "B_o_FP"
    return replace(case, label_class=cls, auto=True)


def jsonable(x: Any) -> Any:
    """NaN/inf -> None, numpy scalars -> Python, tuples -> lists, recursively (strict JSON)."""
    if isinstance(x, dict):
        return {str(k): jsonable(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [jsonable(v) for v in x]
    if isinstance(x, np.generic):
        x = x.item()
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x
