"""The model contract (DESIGN.md "Model"): what an ONNX file must carry for the edge to run it.

Written by ``nutsedge export`` (export/), read here; the edge takes shapes and thresholds from
the file, never from constants.

Graph:
    input  ``image``       float32 [1, 3, H, W], RGB scaled to [0, 1]; the resize to H×W
                           happens outside the graph, the normalisation inside it.
    output ``boxes``       float32 [N, 4], x0 y0 x1 y1 in input pixels
    output ``scores``      float32 [N]
    output ``labels``      int64 [N]
    output ``mask_probs``  float32 [N, 1, M, M] per-RoI probabilities (absent for a box-only
                           model); pasting into the frame happens outside the graph.
    output ``centres``     float32 [N, 2], optional: each box's plant centre (u, v input px)
                           from the centre head; without it the decoder's centre is used.
    output ``centre_map``  float32 [1, H/s, W/s], optional: the whole image's plant-centre
                           probabilities (stride s = ``nutsedge.postprocess``'s
                           ``centre_map.stride_px``); its peaks over ``centre_map.peak_threshold``
                           keep crowded plants through duplicate removal (edge/centre_map.py).

``metadata_props`` keys (all strings; JSON where noted): see :data:`REQUIRED_KEYS`.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import Any

CONTRACT_VERSION = 1
INPUT_NAME = "image"
OUTPUT_NAMES = ("boxes", "scores", "labels", "mask_probs")
CENTRES_OUTPUT = "centres"
"""The optional fifth output (a model trained with the centre head)."""

REQUIRED_KEYS = {
    "nutsedge.contract": "contract version this file follows (int)",
    "nutsedge.input_hw": "JSON [H, W] of the input tensor",
    "nutsedge.class_names": 'JSON list, index = label, e.g. ["background", "nutsedge"]',
    "nutsedge.score_threshold": "default detection score threshold (float)",
    "nutsedge.mask_threshold": "probability above which a pixel is nutsedge (float)",
    "nutsedge.sigma_px": "σ of the NSPM the mask branch learned, px at input scale (float)",
    "nutsedge.opset": "ONNX opset of the export (int)",
    "nutsedge.config_digest": "sha256 of the training configuration",
    "nutsedge.evaluation": "JSON object: the figures the model was shipped with",
    "nutsedge.version": "model version string",
}


class ModelContractError(ValueError):
    """Metadata is missing or malformed; the message names the key."""


@dataclass(frozen=True)
class ModelContract:
    input_hw: tuple[int, int]
    class_names: tuple[str, ...]
    score_threshold: float
    mask_threshold: float
    sigma_px: float
    opset: int
    config_digest: str
    evaluation: dict[str, Any]
    version: str
    extra: dict[str, str]

    def to_metadata(self) -> dict[str, str]:
        """The ``metadata_props`` that describe this contract (the exporter writes these)."""
        return {
            "nutsedge.contract": str(CONTRACT_VERSION),
            "nutsedge.input_hw": json.dumps(list(self.input_hw)),
            "nutsedge.class_names": json.dumps(list(self.class_names)),
            "nutsedge.score_threshold": repr(self.score_threshold),
            "nutsedge.mask_threshold": repr(self.mask_threshold),
            "nutsedge.sigma_px": repr(self.sigma_px),
            "nutsedge.opset": str(self.opset),
            "nutsedge.config_digest": self.config_digest,
            "nutsedge.evaluation": json.dumps(self.evaluation),
            "nutsedge.version": self.version,
            **self.extra,
        }


def parse_metadata(meta: dict[str, str], *, where: str = "model") -> ModelContract:
    """Validate ``metadata_props`` against this edge's contract version."""
    missing = [k for k in REQUIRED_KEYS if k not in meta]
    if missing:
        raise ModelContractError(
            f"{where}: metadata lacks {', '.join(missing)}; this is not a nutsedge export "
            "(make one with `nutsedge export CHECKPOINT --out model.onnx`)"
        )

    def get(key: str, kind: type) -> Any:
        try:
            value = json.loads(meta[key]) if kind in (list, dict) else kind(meta[key])
        except (ValueError, TypeError) as exc:
            raise ModelContractError(
                f"{where}: metadata {key}={meta[key]!r} is not a valid {REQUIRED_KEYS[key]}"
            ) from exc
        if kind in (list, dict) and not isinstance(value, kind):
            raise ModelContractError(f"{where}: metadata {key} must be a JSON {kind.__name__}")
        return value

    version = get("nutsedge.contract", int)
    if version != CONTRACT_VERSION:
        raise ModelContractError(
            f"{where}: model contract v{version}, this edge understands v{CONTRACT_VERSION}; "
            "export the model again with this version, or update the edge"
        )
    hw = get("nutsedge.input_hw", list)
    if len(hw) != 2 or not all(isinstance(v, int) and v >= 16 for v in hw):
        raise ModelContractError(
            f"{where}: metadata nutsedge.input_hw must be [H, W] integers >= 16, got {hw}"
        )
    names = get("nutsedge.class_names", list)
    if len(names) < 2 or not all(isinstance(n, str) for n in names):
        raise ModelContractError(f"{where}: metadata nutsedge.class_names must list >= 2 names, got {names}")
    score = get("nutsedge.score_threshold", float)
    mask = get("nutsedge.mask_threshold", float)
    for key, v in (("nutsedge.score_threshold", score), ("nutsedge.mask_threshold", mask)):
        if not 0.0 <= v <= 1.0:
            raise ModelContractError(f"{where}: metadata {key} must be in [0, 1], got {v}")
    return ModelContract(
        input_hw=(int(hw[0]), int(hw[1])),
        class_names=tuple(names),
        score_threshold=score,
        mask_threshold=mask,
        sigma_px=get("nutsedge.sigma_px", float),
        opset=get("nutsedge.opset", int),
        config_digest=meta["nutsedge.config_digest"],
        evaluation=get("nutsedge.evaluation", dict),
        version=meta["nutsedge.version"],
        extra={k: v for k, v in meta.items() if k not in REQUIRED_KEYS},
    )
