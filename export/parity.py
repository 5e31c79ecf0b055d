"""torch vs onnxruntime on the same inputs: detections matched one to one, then compared.

Every export runs this (DESIGN.md: "Always compare ONNX Runtime with torch on the same input").
Matching is greedy: torch detections in descending score order each take the unmatched ONNX
detection of the same label with the highest box IoU, which must be >= :data:`MATCH_IOU`. Then
boxes, scores and per-RoI mask probabilities must agree within the tolerances below.

Near-ties: a randomly initialised model gives many detections with almost equal scores, and a
1e-7 difference can swap which of two candidates survives the top-k cut or the score threshold.
A detection left unmatched is therefore tolerated only when its score lies within
:data:`SCORE_ATOL` of the other side's lowest kept score or of the score threshold (it sat on
the boundary); the count of such boundary swaps is reported, and any other unmatched detection
fails the parity.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from export.scenes import Frame, to_input

BOX_ATOL_PX = 1e-2
"""Largest box coordinate difference, input pixels."""
SCORE_ATOL = 1e-3
MASK_ATOL = 1e-3
"""Largest per-pixel difference of the per-RoI mask probabilities."""
MATCH_IOU = 0.9


@dataclass(frozen=True)
class Tolerances:
    """How far two runs of one model may differ on matched detections."""

    box_px: float = BOX_ATOL_PX
    score: float = SCORE_ATOL
    mask: float = MASK_ATOL


EXACT = Tolerances()
"""torch vs onnxruntime, both float32: only rounding may differ."""
FP16_STORAGE = Tolerances(box_px=0.25, score=5e-3, mask=2e-2)
"""float32 file vs the same file with fp16 weights: the rounding of the weights (~1e-3 relative)
moves boxes by a few hundredths of a pixel and probabilities by a few thousandths."""

Outputs = dict[str, npt.NDArray[np.generic]]
Runner = Callable[[npt.NDArray[np.float32]], Outputs]


class ParityError(RuntimeError):
    """onnxruntime and torch disagree beyond the stated tolerances."""


@dataclass(frozen=True, kw_only=True)
class FrameParity:
    name: str
    n_torch: int
    n_onnx: int
    matched: int
    boundary_swaps: int
    max_box_diff_px: float
    max_score_diff: float
    max_mask_diff: float
    failures: tuple[str, ...]
    max_centre_diff_px: float | None = None
    """Of the centre head's output, None for a model without one."""
    max_centre_map_diff: float | None = None
    """Of the centre map (probabilities), None for a model without one."""

    @property
    def ok(self) -> bool:
        return not self.failures


@dataclass(frozen=True, kw_only=True)
class ParityReport:
    frames: tuple[FrameParity, ...]

    @property
    def ok(self) -> bool:
        return all(f.ok for f in self.frames)

    def summary(self) -> str:
        lines = [
            f"{f.name}: torch {f.n_torch} / onnx {f.n_onnx} detections, {f.matched} matched, "
            f"{f.boundary_swaps} boundary swaps, max |Δbox| {f.max_box_diff_px:.2e} px, "
            f"|Δscore| {f.max_score_diff:.2e}, |Δmask| {f.max_mask_diff:.2e}"
            + ("" if f.max_centre_diff_px is None else f", |Δcentre| {f.max_centre_diff_px:.2e} px")
            + ("" if f.max_centre_map_diff is None else f", |Δcentre map| {f.max_centre_map_diff:.2e}")
            + ("" if f.ok else " FAIL: " + "; ".join(f.failures))
            for f in self.frames
        ]
        return "\n".join(lines)

    def to_dict(self) -> dict[str, object]:
        return {
            "tolerances": {
                "box_atol_px": BOX_ATOL_PX,
                "score_atol": SCORE_ATOL,
                "mask_atol": MASK_ATOL,
                "match_iou": MATCH_IOU,
            },
            "frames": [
                {
                    "name": f.name,
                    "n_torch": f.n_torch,
                    "n_onnx": f.n_onnx,
                    "matched": f.matched,
                    "boundary_swaps": f.boundary_swaps,
                    "max_box_diff_px": f.max_box_diff_px,
                    "max_score_diff": f.max_score_diff,
                    "max_mask_diff": f.max_mask_diff,
                    "max_centre_diff_px": f.max_centre_diff_px,
                    **(
                        {}
                        if f.max_centre_map_diff is None
                        else {"max_centre_map_diff": f.max_centre_map_diff}
                    ),
                }
                for f in self.frames
            ],
        }


def box_iou_np(a: npt.NDArray[np.float32], b: npt.NDArray[np.float32]) -> npt.NDArray[np.float64]:
    """IoU [len(a), len(b)] of xyxy boxes; empty input gives an empty matrix."""
    a64 = np.asarray(a, np.float64).reshape(-1, 4)
    b64 = np.asarray(b, np.float64).reshape(-1, 4)
    lt = np.maximum(a64[:, None, :2], b64[None, :, :2])
    rb = np.minimum(a64[:, None, 2:], b64[None, :, 2:])
    inter = np.clip(rb - lt, 0, None).prod(-1)
    area_a = np.clip(a64[:, 2:] - a64[:, :2], 0, None).prod(-1)
    area_b = np.clip(b64[:, 2:] - b64[:, :2], 0, None).prod(-1)
    union = area_a[:, None] + area_b[None, :] - inter
    return np.where(union > 0, inter / np.where(union > 0, union, 1.0), 0.0)


def match_greedy(
    boxes_a: npt.NDArray[np.float32],
    scores_a: npt.NDArray[np.float32],
    labels_a: npt.NDArray[np.int64],
    boxes_b: npt.NDArray[np.float32],
    labels_b: npt.NDArray[np.int64],
    *,
    min_iou: float = MATCH_IOU,
) -> list[tuple[int, int]]:
    """Pairs (i in a, j in b): a by descending score takes b's best same-label IoU >= min_iou."""
    iou = box_iou_np(boxes_a, boxes_b)
    taken = np.zeros(len(boxes_b), bool)
    pairs: list[tuple[int, int]] = []
    for i in np.argsort(-np.asarray(scores_a), kind="stable"):
        if iou.shape[1] == 0:
            break
        cand = np.where(~taken & (labels_b == labels_a[i]), iou[i], -1.0)
        j = int(np.argmax(cand))
        if cand[j] >= min_iou:
            taken[j] = True
            pairs.append((int(i), j))
    return pairs


def compare_outputs(
    name: str, ref: Outputs, got: Outputs, *, score_thresh: float, tol: Tolerances = EXACT
) -> FrameParity:
    """Compare one frame's torch outputs (``ref``) with onnxruntime's (``got``)."""
    rb = np.asarray(ref["boxes"], np.float32).reshape(-1, 4)
    gb = np.asarray(got["boxes"], np.float32).reshape(-1, 4)
    rs = np.asarray(ref["scores"], np.float32).reshape(-1)
    gs = np.asarray(got["scores"], np.float32).reshape(-1)
    rl = np.asarray(ref["labels"], np.int64).reshape(-1)
    gl = np.asarray(got["labels"], np.int64).reshape(-1)
    pairs = match_greedy(rb, rs, rl, gb, gl)
    failures: list[str] = []
    ii = np.array([p[0] for p in pairs], int)
    jj = np.array([p[1] for p in pairs], int)
    box_d = float(np.abs(rb[ii] - gb[jj]).max()) if len(pairs) else 0.0
    score_d = float(np.abs(rs[ii] - gs[jj]).max()) if len(pairs) else 0.0
    mask_d = 0.0
    if "mask_probs" in ref and len(pairs):
        mask_d = float(np.abs(np.asarray(ref["mask_probs"])[ii] - np.asarray(got["mask_probs"])[jj]).max())
    if box_d > tol.box_px:
        failures.append(f"box differs by {box_d:.3g} px > {tol.box_px}")
    centre_d: float | None = None
    if "centres" in ref:
        centre_d = 0.0
        if len(pairs):
            centre_d = float(np.abs(np.asarray(ref["centres"])[ii] - np.asarray(got["centres"])[jj]).max())
        if centre_d > tol.box_px:
            failures.append(f"plant centre differs by {centre_d:.3g} px > {tol.box_px}")
    map_d: float | None = None
    if "centre_map" in ref:
        map_d = float(np.abs(np.asarray(ref["centre_map"]) - np.asarray(got["centre_map"])).max())
        if map_d > tol.mask:
            failures.append(f"centre map differs by {map_d:.3g} > {tol.mask}")
    if score_d > tol.score:
        failures.append(f"score differs by {score_d:.3g} > {tol.score}")
    if mask_d > tol.mask:
        failures.append(f"mask probability differs by {mask_d:.3g} > {tol.mask}")
    swaps = 0
    for side, scores, other, used in (
        ("torch", rs, gs, set(ii.tolist())),
        ("onnx", gs, rs, set(jj.tolist())),
    ):
        floor = float(other.min()) if len(other) else score_thresh
        for k in range(len(scores)):
            if k in used:
                continue
            s = float(scores[k])
            if abs(s - floor) <= tol.score or abs(s - score_thresh) <= tol.score:
                swaps += 1
            else:
                failures.append(f"{side} detection {k} (score {s:.4f}) has no match at IoU >= {MATCH_IOU}")
    return FrameParity(
        name=name,
        n_torch=len(rs),
        n_onnx=len(gs),
        matched=len(pairs),
        boundary_swaps=swaps,
        max_box_diff_px=box_d,
        max_score_diff=score_d,
        max_mask_diff=mask_d,
        failures=tuple(failures),
        max_centre_diff_px=centre_d,
        max_centre_map_diff=map_d,
    )


def check_parity(
    frames: Sequence[Frame],
    *,
    torch_run: Runner,
    onnx_run: Runner,
    score_thresh: float,
    tol: Tolerances = EXACT,
) -> ParityReport:
    """Run both on every frame (same float32 input) and compare; never raises, see ``.ok``."""
    results = []
    for f in frames:
        x = to_input(f.rgb)
        results.append(compare_outputs(f.name, torch_run(x), onnx_run(x), score_thresh=score_thresh, tol=tol))
    return ParityReport(frames=tuple(results))
