"""CPU inference with onnxruntime for a model that follows edge.model_contract.

The session is created once, with explicit threads and provider. A frame is resized to the
model's input size (INTER_AREA) and scaled to [0, 1] outside the graph; boxes come back in
frame pixels, and each instance's per-RoI probability map is pasted at its box's resolution in
the frame (``edge.skeleton.box_map_from_roi``), which is what the skeleton decoder takes.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import numpy.typing as npt

from edge.model_contract import INPUT_NAME, ModelContract, ModelContractError, parse_metadata
from edge.skeleton import box_map_from_roi

SHIPPED_MODEL = Path(__file__).resolve().parent / "models" / "nutsedge_edge.onnx"


class ModelError(RuntimeError):
    """The model file is missing, corrupt or incompatible; nothing should start."""


@dataclass(frozen=True)
class Instance:
    """One detected plant in frame pixels."""

    box_xyxy_px: tuple[float, float, float, float]
    score: float
    prob_box: npt.NDArray[np.float32]
    """P_o over the box (clipped to the frame), float32 [h, w] in [0, 1]."""
    offset_uv_px: tuple[int, int]
    """Frame pixel of ``prob_box[0, 0]``."""


@dataclass(frozen=True)
class InferenceResult:
    instances: tuple[Instance, ...]
    timings_ms: dict[str, float] = field(default_factory=dict)


class InferenceEngine:
    """``InferenceEngine(model_path=..., threads=2).infer(frame_rgb)``."""

    def __init__(self, *, model_path: str | Path, threads: int = 2, score_threshold: float | None = None):
        import onnxruntime as ort

        path = Path(model_path)
        if not path.is_file():
            raise ModelError(f"{path}: no such model file; give model.path or run `nutsedge export`")
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = threads
        opts.inter_op_num_threads = 1
        opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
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
        self.has_masks = "mask_probs" in outputs
        self.output_names = [n for n in ("boxes", "scores", "mask_probs") if n in outputs]
        self.path = path
        self.score_threshold = self.contract.score_threshold if score_threshold is None else score_threshold

    def preprocess(self, frame_rgb: npt.NDArray[np.uint8]) -> npt.NDArray[np.float32]:
        if frame_rgb.dtype != np.uint8 or frame_rgb.ndim != 3 or frame_rgb.shape[2] != 3:
            raise ValueError(f"a frame must be uint8 RGB [H, W, 3], got {frame_rgb.dtype} {frame_rgb.shape}")
        h, w = self.contract.input_hw
        small = cv2.resize(frame_rgb, (w, h), interpolation=cv2.INTER_AREA)
        return (small.astype(np.float32) * np.float32(1 / 255.0)).transpose(2, 0, 1)[None].copy()

    def infer(self, frame_rgb: npt.NDArray[np.uint8]) -> InferenceResult:
        t0 = time.perf_counter()
        x = self.preprocess(frame_rgb)
        t1 = time.perf_counter()
        out = dict(zip(self.output_names, self.session.run(self.output_names, {INPUT_NAME: x}), strict=True))
        t2 = time.perf_counter()
        fh, fw = frame_rgb.shape[:2]
        ih, iw = self.contract.input_hw
        scale = np.array([fw / iw, fh / ih, fw / iw, fh / ih], np.float32)
        boxes = np.asarray(out["boxes"], np.float32).reshape(-1, 4) * scale
        scores = np.asarray(out["scores"], np.float32).reshape(-1)
        keep = np.flatnonzero(scores >= self.score_threshold)
        masks = np.asarray(out["mask_probs"], np.float32) if self.has_masks else None
        instances = []
        for i in keep:
            box = tuple(float(v) for v in boxes[i])
            if masks is not None:
                roi = masks[i].reshape(masks.shape[-2], masks.shape[-1])
                prob, offset = box_map_from_roi(roi, box, (fh, fw))
            else:
                prob, offset = np.zeros((0, 0), np.float32), (int(box[0]), int(box[1]))
            if prob.size == 0 and masks is not None:
                continue
            instances.append(
                Instance(
                    box_xyxy_px=(box[0], box[1], box[2], box[3]),
                    score=float(scores[i]),
                    prob_box=prob,
                    offset_uv_px=offset,
                )
            )
        t3 = time.perf_counter()
        timings = {"preprocess": (t1 - t0) * 1e3, "onnxruntime": (t2 - t1) * 1e3, "paste": (t3 - t2) * 1e3}
        return InferenceResult(instances=tuple(instances), timings_ms=timings)
