"""CPU inference with onnxruntime for a model that follows edge.model_contract.

The session is created once, with explicit threads and provider. A frame is resized to the
model's input size (INTER_AREA) and scaled to [0, 1] outside the graph; boxes come back in
frame pixels, and each instance's per-RoI probability map is pasted at its box's resolution in
the frame (``edge.skeleton.box_map_from_roi``), which is what the skeleton decoder takes.
"""

from __future__ import annotations

import json
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt

from edge.centre_map import (
    CentreMapError,
    CentreMapSpec,
    centre_map_peaks,
    check_centre_map,
    claimed_peak,
    parse_centre_map_spec,
)
from edge.model_contract import INPUT_NAME, ModelContract, ModelContractError, parse_metadata
from edge.skeleton import box_map_from_roi

SHIPPED_MODEL = Path(__file__).resolve().parent / "models" / "nutsedge_edge.onnx"


class ModelError(RuntimeError):
    """The model file is missing, corrupt or incompatible; nothing should start."""


ABSURD_BOX_FRAMES = 2.0
"""A box reaching more than this many frame widths (heights) outside the frame, or wider
(taller) than this many frames, is not a plant: the model's output is broken (issue 13)."""

MAX_MASK_PX = 512
"""Per-RoI masks are small (28 px for the shipped model); a larger one is a broken graph."""
SCORE_SLACK = 1e-5
"""Rounding a score may show past [0, 1] (fp16 weights); anything further is broken."""

ModelOutputReason = str
"""``"non_finite"`` | ``"wrong_shape"`` | ``"absurd_box"`` | ``"bad_score"``."""


class ModelOutputError(ValueError):
    """One frame's model output breaks the contract (non-finite values, wrong shapes, absurd
    boxes, scores outside [0, 1]); the frame is dropped, nothing from it is trusted.

    ``reason`` is a short key for counting; the message says what was found."""

    def __init__(self, reason: ModelOutputReason, detail: str) -> None:
        super().__init__(f"model output {reason}: {detail}")
        self.reason = reason


def check_outputs(
    out: dict[str, npt.NDArray[np.floating]], *, frame_wh: tuple[int, int], scale: float
) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.float32], npt.NDArray[np.float32] | None]:
    """Validate one inference's outputs at the engine boundary and return them as
    (boxes_xyxy_px [N, 4] in frame px, scores [N], mask_probs [N, M, M] or None).

    ``scale``: the letterbox factor (input px per frame px). Raises ModelOutputError when the
    shapes disagree (boxes not [N, 4], scores not [N], masks not [N, 1, M, M] / [N, M, M]), any
    value is NaN or infinite, a score is outside [0, 1], or a box is inverted or absurd (see
    :data:`ABSURD_BOX_FRAMES`). Boxes merely overshooting the frame are left to be clipped."""
    raw_boxes = np.asarray(out["boxes"])
    raw_scores = np.asarray(out["scores"])
    if raw_boxes.ndim != 2 or raw_boxes.shape[1] != 4:
        raise ModelOutputError("wrong_shape", f"boxes must be [N, 4], got {list(raw_boxes.shape)}")
    n = raw_boxes.shape[0]
    if raw_scores.shape != (n,):
        raise ModelOutputError(
            "wrong_shape", f"scores must be [{n}] like boxes, got {list(raw_scores.shape)}"
        )
    masks: npt.NDArray[np.float32] | None = None
    if "mask_probs" in out:
        raw_masks = np.asarray(out["mask_probs"])
        shape = list(raw_masks.shape)
        ok = (raw_masks.ndim == 4 and shape[1] == 1) or raw_masks.ndim == 3
        if not ok or shape[0] != n or not 1 <= shape[-1] == shape[-2] <= MAX_MASK_PX:
            raise ModelOutputError(
                "wrong_shape",
                f"mask_probs must be [{n}, 1, M, M] (one square map per box, M <= {MAX_MASK_PX}), got {shape}",
            )
        masks = raw_masks.astype(np.float32, copy=False).reshape(n, shape[-2], shape[-1])
        if not np.all(np.isfinite(masks)):
            raise ModelOutputError(
                "non_finite", f"mask_probs hold {np.count_nonzero(~np.isfinite(masks))} NaN/inf"
            )
    boxes = raw_boxes.astype(np.float32, copy=False)
    scores = raw_scores.astype(np.float32, copy=False)
    for name, arr in (("boxes", boxes), ("scores", scores)):
        if not np.all(np.isfinite(arr)):
            raise ModelOutputError("non_finite", f"{name} hold {np.count_nonzero(~np.isfinite(arr))} NaN/inf")
    if n and (scores.min() < -SCORE_SLACK or scores.max() > 1 + SCORE_SLACK):
        raise ModelOutputError(
            "bad_score", f"scores must be in [0, 1], got {scores.min():g}..{scores.max():g}"
        )
    boxes_px = boxes / np.float32(scale)
    if n:
        fw, fh = frame_wh
        w, h = boxes_px[:, 2] - boxes_px[:, 0], boxes_px[:, 3] - boxes_px[:, 1]
        lo = np.array([-ABSURD_BOX_FRAMES * fw, -ABSURD_BOX_FRAMES * fh] * 2, np.float32)
        hi = np.array([(1 + ABSURD_BOX_FRAMES) * fw, (1 + ABSURD_BOX_FRAMES) * fh] * 2, np.float32)
        bad = (
            (w < 0)
            | (h < 0)
            | (w > ABSURD_BOX_FRAMES * fw)
            | (h > ABSURD_BOX_FRAMES * fh)
            | np.any((boxes_px < lo) | (boxes_px > hi), axis=1)
        )
        if np.any(bad):
            k = int(np.flatnonzero(bad)[0])
            raise ModelOutputError(
                "absurd_box",
                f"{np.count_nonzero(bad)} box(es) inverted or far beyond the {fw}x{fh} frame, "
                f"e.g. {[round(float(c), 1) for c in boxes_px[k]]} px",
            )
    return boxes_px, scores, masks


def check_centres(
    out: dict[str, npt.NDArray[np.floating]], *, n: int, scale: float
) -> npt.NDArray[np.float32] | None:
    """The optional ``centres`` output [N, 2] (input px) in frame px, or None when the model has
    none; raises ModelOutputError when its shape disagrees with the boxes or a value is NaN/inf."""
    if "centres" not in out:
        return None
    raw = np.asarray(out["centres"])
    if raw.shape != (n, 2):
        raise ModelOutputError(
            "wrong_shape", f"centres must be [{n}, 2] like the boxes, got {list(raw.shape)}"
        )
    if not np.all(np.isfinite(raw)):
        raise ModelOutputError("non_finite", f"centres hold {np.count_nonzero(~np.isfinite(raw))} NaN/inf")
    return raw.astype(np.float32) / np.float32(scale)


def clip_box_px(
    box: tuple[float, float, float, float], frame_wh: tuple[int, int]
) -> tuple[float, float, float, float]:
    """A box x0 y0 x1 y1 (frame px) clipped to the frame [0, W] x [0, H]."""
    fw, fh = frame_wh
    return (
        min(max(box[0], 0.0), float(fw)),
        min(max(box[1], 0.0), float(fh)),
        min(max(box[2], 0.0), float(fw)),
        min(max(box[3], 0.0), float(fh)),
    )


@dataclass(frozen=True)
class Instance:
    """One detected plant in frame pixels."""

    box_xyxy_px: tuple[float, float, float, float]
    score: float
    prob_box: npt.NDArray[np.float32]
    """P_o over the box (clipped to the frame), float32 [h, w] in [0, 1]."""
    offset_uv_px: tuple[int, int]
    """Frame pixel of ``prob_box[0, 0]``."""
    centre_px: tuple[float, float] | None = None
    """The plant centre (u, v frame px) from the model's centre head; None without one."""


@dataclass
class ModelHealth:
    """Whether the model's outputs can be trusted, from its last ``window`` frames.

    Unhealthy once ``max_bad`` of the last ``window`` frames had output that failed
    :func:`check_outputs` (one odd frame is dropped, a model that keeps doing it is not
    trusted); healthy again only after ``window`` good frames in a row."""

    window: int = 20
    max_bad: int = 5
    healthy: bool = True
    recent_bad: deque[bool] = field(default_factory=deque)

    def add(self, *, bad: bool) -> bool:
        """Note one frame; True when ``healthy`` changed."""
        self.recent_bad.append(bad)
        while len(self.recent_bad) > self.window:
            self.recent_bad.popleft()
        bad_count = sum(self.recent_bad)
        was = self.healthy
        if self.healthy and bad_count >= self.max_bad:
            self.healthy = False
        elif not self.healthy and bad_count == 0 and len(self.recent_bad) >= self.window:
            self.healthy = True
        return was != self.healthy

    @property
    def bad_in_window(self) -> int:
        return sum(self.recent_bad)


@dataclass(frozen=True)
class InferenceResult:
    instances: tuple[Instance, ...]
    timings_ms: dict[str, float] = field(default_factory=dict)
    peaks_uv_px: npt.NDArray[np.float64] | None = None
    """Plant centres of the model's centre map (frame px, [K, 2]); None for a model without one."""


def letterbox_scale(frame_wh: tuple[int, int], input_hw: tuple[int, int]) -> float:
    """The training loader's top-left letterbox factor (train/training/data.py): keep aspect, fit."""
    return min(input_hw[1] / frame_wh[0], input_hw[0] / frame_wh[1])


def letterbox(
    frame_rgb: npt.NDArray[np.uint8], input_hw: tuple[int, int]
) -> tuple[npt.NDArray[np.uint8], float]:
    """Resize keeping aspect into a black canvas of the input size, top-left: (canvas, scale)."""
    h, w = frame_rgb.shape[:2]
    ih, iw = input_hw
    s = letterbox_scale((w, h), input_hw)
    nw, nh = min(round(w * s), iw), min(round(h * s), ih)
    resized = cv2.resize(frame_rgb, (nw, nh), interpolation=cv2.INTER_AREA if s < 1 else cv2.INTER_LINEAR)
    if (nw, nh) == (iw, ih):
        return np.asarray(resized, np.uint8), s
    canvas = np.zeros((ih, iw, 3), np.uint8)
    canvas[:nh, :nw] = resized
    return canvas, s


def mask_nms(
    instances: list[Instance],
    *,
    iou_thresh: float,
    prob_thresh: float,
    peaks_uv_px: npt.NDArray[np.float64] | None = None,
) -> list[Instance]:
    """Drop an instance whose mask (P_o > prob_thresh) overlaps a higher-scoring one's by more
    than ``iou_thresh`` IoU. Box NMS alone at 0.5 would also drop overlapping plants; masks of
    two plants overlap far less than their boxes, duplicates of one plant almost entirely.

    With the centre map's peaks (frame px), an overlapping instance is kept when the peak its box
    holds (:func:`edge.centre_map.claimed_peak`: the one nearest its centre) is held by no kept
    instance: a second plant, not the first one twice.

    Each mask lives on its own box; a pair is compared only where the two boxes overlap
    (|A ∩ B| there, |A ∪ B| = |A| + |B| - |A ∩ B|), and pairs whose boxes do not overlap are not
    compared at all (benchmarks/bench_mask_nms.py: drawing both masks on their union box cost 19 ms
    a frame for the carrot model's ten detections, this 1.7 ms)."""
    on = [inst.prob_box > prob_thresh for inst in instances]
    area = [int(np.count_nonzero(m)) for m in on]
    order = sorted(range(len(instances)), key=lambda k: -instances[k].score)
    kept: list[int] = []
    held: set[int] = set()
    for k in order:
        peak = -1 if peaks_uv_px is None else claimed_peak(instances[k].box_xyxy_px, peaks_uv_px)
        overlaps = any(
            _mask_iou(instances[k], on[k], area[k], instances[j], on[j], area[j]) > iou_thresh for j in kept
        )
        if overlaps and (peak < 0 or peak in held):
            continue
        kept.append(k)
        if peak >= 0:
            held.add(peak)
    return [instances[k] for k in sorted(kept)]


def _mask_iou(
    a: Instance,
    on_a: npt.NDArray[np.bool_],
    area_a: int,
    b: Instance,
    on_b: npt.NDArray[np.bool_],
    area_b: int,
) -> float:
    """IoU of two masks given on their own boxes (offset_uv_px, frame px); 0 when both are empty."""
    (ua, va), (ub, vb) = a.offset_uv_px, b.offset_uv_px
    x0, y0 = max(ua, ub), max(va, vb)
    x1, y1 = min(ua + on_a.shape[1], ub + on_b.shape[1]), min(va + on_a.shape[0], vb + on_b.shape[0])
    inter = 0
    if x1 > x0 and y1 > y0:
        inter = int(
            np.count_nonzero(
                on_a[y0 - va : y1 - va, x0 - ua : x1 - ua] & on_b[y0 - vb : y1 - vb, x0 - ub : x1 - ub]
            )
        )
    union = area_a + area_b - inter
    return inter / union if union else 0.0


class Detector:
    """What every engine shares: the training's letterbox, boxes back to frame pixels, the
    per-RoI maps pasted at box resolution, score threshold and mask-aware duplicate removal.
    Subclasses implement :meth:`run` (input [1, 3, H, W] in [0, 1] -> the contract's outputs)."""

    input_hw: tuple[int, int]
    score_threshold: float
    mask_threshold: float = 0.5
    mask_nms_iou: float | None = None
    centre_map: CentreMapSpec | None = None
    """Set when the model has a centre map: its peaks keep crowded plants in :func:`mask_nms`."""
    runtime_name: str = "runtime"

    def run(self, x: npt.NDArray[np.float32]) -> dict[str, npt.NDArray[np.floating]]:
        raise NotImplementedError

    def preprocess(self, frame_rgb: npt.NDArray[np.uint8]) -> npt.NDArray[np.float32]:
        """The model input [1, 3, H, W] in [0, 1] for a frame (see :meth:`prepare`)."""
        return self.prepare(frame_rgb)[0]

    def prepare(self, frame_rgb: npt.NDArray[np.uint8]) -> tuple[npt.NDArray[np.float32], float]:
        """The model input and the letterbox scale (input px per frame px)."""
        if frame_rgb.dtype != np.uint8 or frame_rgb.ndim != 3 or frame_rgb.shape[2] != 3:
            raise ValueError(f"a frame must be uint8 RGB [H, W, 3], got {frame_rgb.dtype} {frame_rgb.shape}")
        canvas, s = letterbox(frame_rgb, self.input_hw)
        return (canvas.astype(np.float32) * np.float32(1 / 255.0)).transpose(2, 0, 1)[None].copy(), s

    def infer(self, frame_rgb: npt.NDArray[np.uint8]) -> InferenceResult:
        """Detections in frame pixels; raises ModelOutputError (see :func:`check_outputs`) when
        the model's output for this frame cannot be trusted."""
        t0 = time.perf_counter()
        x, s = self.prepare(frame_rgb)
        t1 = time.perf_counter()
        out = self.run(x)
        t2 = time.perf_counter()
        fh, fw = frame_rgb.shape[:2]
        boxes, scores, masks = check_outputs(out, frame_wh=(fw, fh), scale=s)
        centres = check_centres(out, n=len(scores), scale=s)
        instances = []
        for i in np.flatnonzero(scores >= self.score_threshold):
            raw = (float(boxes[i, 0]), float(boxes[i, 1]), float(boxes[i, 2]), float(boxes[i, 3]))
            box = clip_box_px(raw, (fw, fh))
            if box[2] <= box[0] or box[3] <= box[1]:
                continue  # wholly outside the frame: nothing of it to spray
            if masks is not None:
                # The RoI maps to the model's whole box; only its part inside the frame is pasted.
                prob, offset = box_map_from_roi(masks[i], raw, (fh, fw))
                if prob.size == 0:
                    continue
            else:
                prob, offset = np.zeros((0, 0), np.float32), (int(box[0]), int(box[1]))
            centre = None if centres is None else (float(centres[i, 0]), float(centres[i, 1]))
            instances.append(
                Instance(
                    box_xyxy_px=box,
                    score=float(scores[i]),
                    prob_box=prob,
                    offset_uv_px=offset,
                    centre_px=centre,
                )
            )
        peaks = None
        if self.centre_map is not None:
            if "centre_map" not in out:
                raise ModelOutputError(
                    "wrong_shape", "the contract names a centre map but the model gave no 'centre_map' output"
                )
            cmap = check_centre_map(
                out["centre_map"], input_hw=self.input_hw, stride_px=self.centre_map.stride_px
            )
            peaks, _ = centre_map_peaks(
                cmap, threshold=self.centre_map.peak_threshold, stride_px=self.centre_map.stride_px, scale=s
            )
        if masks is not None and self.mask_nms_iou is not None:
            instances = mask_nms(
                instances, iou_thresh=self.mask_nms_iou, prob_thresh=self.mask_threshold, peaks_uv_px=peaks
            )
        t3 = time.perf_counter()
        timings = {
            "preprocess": (t1 - t0) * 1e3,
            self.runtime_name: (t2 - t1) * 1e3,
            "paste": (t3 - t2) * 1e3,
        }
        return InferenceResult(instances=tuple(instances), timings_ms=timings, peaks_uv_px=peaks)


class InferenceEngine(Detector):
    """``InferenceEngine(model_path=..., threads=2).infer(frame_rgb)``: the ONNX model on the CPU."""

    runtime_name = "onnxruntime"

    def __init__(self, *, model_path: str | Path, threads: int = 2, score_threshold: float | None = None):
        import onnxruntime as ort

        path = Path(model_path)
        if not path.is_file():
            raise ModelError(f"{path}: no such model file; give model.path or run `nutsedge export`")
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = threads
        opts.inter_op_num_threads = 1
        opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        # Spinning worker threads steal the cores the rest of the loop (decoder, capture, link)
        # needs: measured here, 2 threads went from ~127 to ~77 ms p50 with spinning off.
        opts.add_session_config_entry("session.intra_op.allow_spinning", "0")
        try:
            self.session = ort.InferenceSession(
                str(path), sess_options=opts, providers=["CPUExecutionProvider"]
            )
        except Exception as exc:  # onnxruntime raises its own Fail/InvalidProtobuf types
            raise ModelError(
                f"{path}: not a loadable ONNX model (truncated, corrupt or another file?): {exc}"
            ) from exc
        meta = dict(self.session.get_modelmeta().custom_metadata_map)
        try:
            self.contract: ModelContract = parse_metadata(meta, where=str(path))
        except ModelContractError as exc:
            raise ModelError(str(exc)) from exc
        inputs = {i.name: i for i in self.session.get_inputs()}
        if INPUT_NAME not in inputs:
            raise ModelError(f"{path}: the graph has no input named {INPUT_NAME!r} (has {list(inputs)})")
        shape = inputs[INPUT_NAME].shape
        h, w = self.contract.input_hw
        if len(shape) != 4 or shape[1] != 3 or shape[2] != h or shape[3] != w:
            raise ModelError(f"{path}: input shape {shape} does not match metadata input_hw {[h, w]}")
        outputs = [o.name for o in self.session.get_outputs()]
        for name in ("boxes", "scores"):
            if name not in outputs:
                raise ModelError(f"{path}: the graph has no output {name!r} (has {outputs})")
        self.output_names = [
            n for n in ("boxes", "scores", "mask_probs", "centres", "centre_map") if n in outputs
        ]
        self.path = path
        self.input_hw = self.contract.input_hw
        self.mask_threshold = self.contract.mask_threshold
        postprocess = _postprocess(self.contract.extra, where=str(path))
        self.mask_nms_iou = _postprocess_mask_nms(postprocess, where=str(path))
        self.centre_map = _postprocess_centre_map(postprocess, where=str(path))
        if (self.centre_map is not None) != ("centre_map" in outputs):
            raise ModelError(
                f"{path}: the metadata {'names' if self.centre_map else 'does not name'} a centre map "
                f"(nutsedge.postprocess.centre_map) but the graph {'lacks' if self.centre_map else 'has'} "
                "the output 'centre_map'; re-export the checkpoint with `nutsedge export`"
            )
        self.score_threshold = self.contract.score_threshold if score_threshold is None else score_threshold
        self.graph_score_floor = _postprocess_score_floor(postprocess, where=str(path))

    @property
    def has_masks(self) -> bool:
        return "mask_probs" in self.output_names

    def run(self, x: npt.NDArray[np.float32]) -> dict[str, npt.NDArray[np.floating]]:
        return dict(zip(self.output_names, self.session.run(self.output_names, {INPUT_NAME: x}), strict=True))


def _postprocess(extra: dict[str, str], *, where: str) -> dict[str, Any]:
    """``nutsedge.postprocess``, the post-processing the graph leaves to the edge, parsed once:
    {} when the file has none; ModelError when it is not a JSON object."""
    raw = extra.get("nutsedge.postprocess")
    if raw is None:
        return {}
    try:
        doc = json.loads(raw)
    except ValueError:
        doc = None
    if not isinstance(doc, dict):
        raise ModelError(f"{where}: metadata nutsedge.postprocess is not a JSON object: {raw!r}")
    return doc


def _postprocess_score_floor(postprocess: dict[str, Any], *, where: str) -> float | None:
    """Its ``box_score_thresh_in_graph``: the score under which the graph itself drops detections
    (they never reach the mask head, so a lower edge threshold finds nothing more); None if unsaid."""
    value = postprocess.get("box_score_thresh_in_graph")
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0 <= value <= 1:
        raise ModelError(
            f"{where}: metadata nutsedge.postprocess.box_score_thresh_in_graph must be in [0, 1], got {value!r}"
        )
    return float(value)


def _postprocess_centre_map(postprocess: dict[str, Any], *, where: str) -> CentreMapSpec | None:
    """Its ``centre_map`` {"stride_px": 8, "peak_threshold": 0.4}, or None."""
    try:
        return parse_centre_map_spec(postprocess)
    except CentreMapError as exc:
        raise ModelError(f"{where}: metadata nutsedge.postprocess: {exc}") from exc


def _postprocess_mask_nms(postprocess: dict[str, Any], *, where: str) -> float | None:
    """Its ``mask_nms_iou`` (e.g. 0.5): duplicate removal left to the edge."""
    value = postprocess.get("mask_nms_iou")
    if value is None:
        return None
    if not isinstance(value, int | float) or not 0 < value <= 1:
        raise ModelError(
            f"{where}: metadata nutsedge.postprocess.mask_nms_iou must be in (0, 1], got {value!r}"
        )
    return float(value)
