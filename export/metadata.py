"""The ``metadata_props`` of an export (DESIGN.md "Model"; edge/model_contract.py reads them).

Required keys come from :class:`edge.model_contract.ModelContract`; extra keys describe the
architecture and the post-processing the graph leaves to the edge (``nutsedge.postprocess``).
"""

from __future__ import annotations

import datetime
import hashlib
import json
from pathlib import Path
from typing import Any

from edge.model_contract import ModelContract
from train.model.centre_map import STRIDE_PX as CENTRE_MAP_STRIDE_PX
from train.training.config import RunConfig

CLASS_NAMES = ("background", "nutsedge")
DEFAULT_SCORE_THRESHOLD = 0.5
DEFAULT_MASK_THRESHOLD = 0.5
DEFAULT_FRAME_WIDTH_PX = 1200
"""Width of the dataset frames σ is given in (train.sigma_px, 1200×800 frames)."""


def config_digest(config_dict: dict[str, Any]) -> str:
    """sha256 (hex) of the canonical JSON (sorted keys, no spaces) of the training config."""
    text = json.dumps(config_dict, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(text.encode()).hexdigest()


def sigma_at_input_px(sigma_dataset_px: float, *, input_width_px: int, frame_width_px: int) -> float:
    """σ of eq. (3) rescaled from dataset pixels to input pixels (the data loader's scale)."""
    return sigma_dataset_px * input_width_px / frame_width_px


def build_contract(
    *,
    config: RunConfig,
    config_dict: dict[str, Any],
    opset: int,
    evaluation: dict[str, Any],
    score_threshold: float | None = None,
    mask_threshold: float = DEFAULT_MASK_THRESHOLD,
    frame_width_px: int = DEFAULT_FRAME_WIDTH_PX,
    extra: dict[str, str] | None = None,
    today: datetime.date | None = None,
) -> ModelContract:
    """The contract of a model trained with ``config``.

    score_threshold: explicit, else ``evaluation["score_threshold"]``, else 0.5.
    """
    m = config.model
    digest = config_digest(config_dict)
    if score_threshold is None:
        score_threshold = float(evaluation.get("score_threshold", DEFAULT_SCORE_THRESHOLD))
    day = (today or datetime.date.today()).strftime("%Y%m%d")
    postprocess: dict[str, Any] = {
        "box_nms_iou": m.box_nms_thresh,
        "mask_nms_iou": m.mask_nms_thresh,
        "in_graph": ["box_score_thresh", "box_nms", "top_k"],
        "box_score_thresh_in_graph": m.box_score_thresh,
        "detections_per_img": m.detections_per_img,
    }
    if m.centre_map:
        postprocess["centre_map"] = {
            "stride_px": CENTRE_MAP_STRIDE_PX,
            "peak_threshold": m.centre_map_peak_threshold,
        }
    meta_extra = {
        "nutsedge.architecture": m.architecture,
        "nutsedge.mask_loss": m.mask_loss,
        "nutsedge.backbone": m.backbone,
        "nutsedge.mask_resolution": str(m.mask_resolution),
        "nutsedge.postprocess": json.dumps(postprocess),
        "nutsedge.sigma_px_dataset": repr(config.train.sigma_px),
        "nutsedge.sigma_frame_width_px": str(frame_width_px),
        "nutsedge.normalisation": json.dumps({"in_graph": True, "input_range": [0, 1], "layout": "RGB"}),
        **(extra or {}),
    }
    return ModelContract(
        input_hw=(m.input_height_px, m.input_width_px),
        class_names=CLASS_NAMES
        if m.num_classes == 2
        else ("background", *(f"class_{i}" for i in range(1, m.num_classes))),
        score_threshold=float(score_threshold),
        mask_threshold=float(mask_threshold),
        sigma_px=sigma_at_input_px(
            config.train.sigma_px, input_width_px=m.input_width_px, frame_width_px=frame_width_px
        ),
        opset=opset,
        config_digest=digest,
        evaluation=evaluation,
        version=f"nutsedge-edge-{day}-{digest[:8]}",
        extra=meta_extra,
    )


def write_metadata(path: Path, metadata: dict[str, str]) -> None:
    """Replace the ONNX file's ``metadata_props`` with ``metadata`` (in place)."""
    import onnx

    model = onnx.load(str(path))
    del model.metadata_props[:]
    for key, value in sorted(metadata.items()):
        prop = model.metadata_props.add()
        prop.key, prop.value = key, value
    model.producer_name = "nutsedge export"
    model.model_version = onnx_model_version()
    model.doc_string = onnx_doc_string(metadata)
    onnx.save(model, str(path))


def onnx_model_version(now: datetime.datetime | None = None) -> int:
    """ONNX's integer ``model_version``: the export's UTC time as YYYYMMDDHHMMSS (non-zero, and a
    later export has a larger one). The full identity is ``nutsedge.version`` in the metadata."""
    t = now or datetime.datetime.now(datetime.UTC)
    return int(t.strftime("%Y%m%d%H%M%S"))


def onnx_doc_string(metadata: dict[str, str]) -> str:
    """One paragraph a person reads in Netron or ``onnx.load(...).doc_string``."""
    get = metadata.get
    return (
        f"nutsedge weed detector {get('nutsedge.version', '?')}: "
        f"{get('nutsedge.architecture', 'Mask R-CNN')} ({get('nutsedge.backbone', '?')} backbone, "
        f"{get('nutsedge.mask_loss', '?')} mask loss), input {get('nutsedge.input_hw', '?')} (H, W) "
        f"RGB in [0, 1], classes {get('nutsedge.class_names', '?')}. Outputs boxes, scores, labels and "
        "per-RoI mask probabilities, pasted outside the graph. metadata_props hold the contract that "
        "nutsedge's edge reads (edge/model_contract.py); exported by `nutsedge export`."
    )


def read_metadata(path: Path) -> dict[str, str]:
    import onnx

    model = onnx.load(str(path), load_external_data=False)
    return {p.key: p.value for p in model.metadata_props}
