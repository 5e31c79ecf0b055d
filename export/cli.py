"""``nutsedge export CHECKPOINT --out model.onnx``: the trained model as the edge's ONNX contract.

Library apart from the entry point: this parses arguments and calls export.pipeline.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="nutsedge export",
        description="Export a trained checkpoint to one ONNX file (edge/model_contract.py) and "
        "check it against torch in onnxruntime; fails (exit 1) when parity does not hold.",
    )
    p.add_argument(
        "checkpoint",
        type=Path,
        help="a .pt checkpoint, model_final.pt, a training run folder, or an exported .onnx file "
        "(with --config) to export again with other inference settings",
    )
    p.add_argument(
        "--config",
        type=Path,
        default=None,
        help="with an .onnx file: the training config it was trained with (e.g. "
        "configs/edge_v4_stage15.toml for the shipped model); its weights are read back exactly",
    )
    p.add_argument("--out", type=Path, required=True, help="the .onnx file to write")
    p.add_argument(
        "--eval-json",
        type=Path,
        default=None,
        help="evaluation figures (JSON object) to ship in the metadata",
    )
    p.add_argument(
        "--score-threshold",
        type=float,
        default=None,
        help="default detection threshold the edge uses (else evaluation's score_threshold, else 0.5)",
    )
    p.add_argument(
        "--frame-width-px",
        type=int,
        default=1200,
        help="width of the dataset frames train.sigma_px is given in (default 1200)",
    )
    p.add_argument(
        "--fp16-weights",
        action="store_true",
        help="store weights as fp16 (half the file; same speed and parity measured here)",
    )
    p.add_argument(
        "--detections-per-img",
        type=int,
        default=None,
        help="at most this many plants a frame (default: the training config's); the field's "
        "density sets it: every detection above --box-score-thresh costs a mask-head pass",
    )
    p.add_argument(
        "--box-score-thresh",
        type=float,
        default=None,
        help="detections below this score never reach the mask head (default: the training "
        "config's model.box_score_thresh); keep it below the edge's score threshold",
    )
    p.add_argument(
        "--box-nms-thresh",
        type=float,
        default=None,
        help="class-wise box NMS IoU inside the graph (default: the training config's "
        "model.box_nms_thresh); higher leaves more overlapping boxes to the edge's peak-aware "
        "duplicate removal, which tells two crowded plants from one plant twice",
    )
    p.add_argument(
        "--rpn-proposals",
        type=int,
        default=None,
        metavar="N",
        help="region proposals kept after the RPN's NMS for the box head (default: the training "
        "config's model.rpn_post_nms_top_n_test); each costs a box-head pass; evaluate the file: "
        "on the cart model, 100 instead of 50 found more plants and as many more false ones",
    )
    p.add_argument(
        "--peak-threshold",
        type=float,
        default=None,
        help="for a model with a centre map: the probability at which a map cell is a plant centre "
        "(default: the training config's model.centre_map_peak_threshold, 0.4); lower keeps more "
        "crowded plants and more duplicates",
    )
    p.add_argument(
        "--seed-peaks",
        type=int,
        default=None,
        metavar="K",
        help="for a model with a centre map: its K strongest peaks also become proposals for the "
        "box head (default: the training config's model.centre_map_seeds, 0 = none); finds plants "
        "the RPN gave no good box; each peak costs a box-head pass a side",
    )
    p.add_argument(
        "--seed-threshold",
        type=float,
        default=None,
        help="with --seed-peaks: the map probability a seed peak needs (default: the training "
        "config's model.centre_map_seed_threshold, 0.2)",
    )
    p.add_argument(
        "--input-size",
        default=None,
        metavar="WxH",
        help="run the network at this input size instead of the training config's (e.g. 512x384 "
        "for a model trained at 576x432: ~0.8x the pixels and the latency; plants look that much "
        "smaller to it, so evaluate the file before shipping it)",
    )
    p.add_argument(
        "--threads",
        type=int,
        default=1,
        help="torch and onnxruntime threads for the parity check (default 1: on a loaded 2-core machine "
        "two spinning OpenMP threads made torch eager 30x slower)",
    )
    return p


def _read_eval(path: Path | None) -> dict[str, Any] | None:
    if path is None:
        return None
    try:
        doc = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise ValueError(f"--eval-json {path}: not a readable JSON file ({exc})") from exc
    if not isinstance(doc, dict):
        raise ValueError(f"--eval-json {path}: must hold a JSON object, got {type(doc).__name__}")
    return doc


def _load(checkpoint: Path, config: Path | None) -> Any:
    """The trained model: a checkpoint or run folder, or an ONNX file read with ``--config``."""
    from export.checkpoint_io import CheckpointReadError, load_onnx_weights, load_trained

    if checkpoint.suffix == ".onnx":
        if config is None:
            raise CheckpointReadError(
                f"{checkpoint}: an ONNX file carries no training config; give the one it was trained with, "
                "--config CONFIG.toml (the shipped model: configs/edge_v4_stage15.toml)"
            )
        return load_onnx_weights(checkpoint, config)
    if config is not None:
        raise CheckpointReadError(f"--config: only with an .onnx file; {checkpoint} carries its own config")
    return load_trained(checkpoint)


def with_inference_limits(
    loaded: Any, detections: int | None, score_thresh: float | None, nms_thresh: float | None = None
) -> Any:
    """``loaded`` (export.checkpoint_io.LoadedModel) with the detection cap, the mask head's
    score floor and the box NMS IoU changed for inference, in the model, its config and the
    recorded config."""
    changes: dict[str, Any] = {}
    if nms_thresh is not None and not 0 < nms_thresh <= 1:
        raise ValueError(f"--box-nms-thresh: in (0, 1], got {nms_thresh}")
    if detections is not None and not 1 <= detections <= 100:
        raise ValueError(f"--detections-per-img: in [1, 100], got {detections}")
    if score_thresh is not None and not 0 <= score_thresh < 1:
        raise ValueError(f"--box-score-thresh: in [0, 1), got {score_thresh}")
    if nms_thresh is not None:
        loaded.model.roi_heads.nms_thresh = nms_thresh
        changes["box_nms_thresh"] = nms_thresh
    if detections is not None:
        loaded.model.roi_heads.detections_per_img = detections
        changes["detections_per_img"] = detections
    if score_thresh is not None:
        loaded.model.roi_heads.score_thresh = score_thresh
        changes["box_score_thresh"] = score_thresh
    return with_model_settings(loaded, changes)


def with_rpn_proposals(loaded: Any, proposals: int | None) -> Any:
    """``loaded`` with the proposals kept after the RPN's NMS at inference changed, in the model,
    its config and the recorded config. The candidates before NMS (``rpn_pre_nms_top_n_test``,
    per feature level) are left as trained."""
    if proposals is None:
        return loaded
    if not 1 <= proposals <= 1000:
        raise ValueError(f"--rpn-proposals: in [1, 1000], got {proposals}")
    loaded.model.rpn._post_nms_top_n["testing"] = proposals
    return with_model_settings(loaded, {"rpn_post_nms_top_n_test": proposals})


def with_model_settings(loaded: Any, changes: dict[str, Any]) -> Any:
    """``loaded`` with ``[model]`` settings changed in its config and its recorded config (the
    contract's digest follows); the module itself is the caller's to change."""
    import dataclasses

    if not changes:
        return loaded
    config = dataclasses.replace(loaded.config, model=dataclasses.replace(loaded.config.model, **changes))
    config_dict = {**loaded.config_dict, "model": {**loaded.config_dict.get("model", {}), **changes}}
    return dataclasses.replace(loaded, config=config, config_dict=config_dict)


def _require_centre_map(loaded: Any, flags: str) -> None:
    """ValueError naming ``flags`` unless ``loaded`` has the centre map they act on."""
    if not loaded.config.model.centre_map:
        raise ValueError(f"{flags}: this model has no centre map (model.centre_map = false)")


def with_peak_threshold(loaded: Any, threshold: float | None) -> Any:
    """``loaded`` with the centre map's peak threshold changed in its config (the contract's
    ``nutsedge.postprocess`` follows; the graph is the same)."""
    if threshold is None:
        return loaded
    _require_centre_map(loaded, "--peak-threshold")
    if not 0 < threshold < 1:
        raise ValueError(f"--peak-threshold: in (0, 1), got {threshold}")
    return with_model_settings(loaded, {"centre_map_peak_threshold": threshold})


def with_seed_peaks(loaded: Any, count: int | None, threshold: float | None) -> Any:
    """``loaded`` with the centre map's seed proposals (count, threshold) changed, in the model,
    its config and the recorded config."""
    if count is None and threshold is None:
        return loaded
    _require_centre_map(loaded, "--seed-peaks/--seed-threshold")
    if count is not None and not 0 <= count <= 200:
        raise ValueError(f"--seed-peaks: in [0, 200], got {count}")
    if threshold is not None:
        if not 0 < threshold < 1:
            raise ValueError(f"--seed-threshold: in (0, 1), got {threshold}")
        if (count if count is not None else loaded.config.model.centre_map_seeds) == 0:
            raise ValueError(
                "--seed-threshold: needs --seed-peaks K > 0 (this model's model.centre_map_seeds is 0)"
            )
    changes: dict[str, Any] = {}
    if count is not None:
        loaded.model.roi_heads.seed_count = count
        changes["centre_map_seeds"] = count
        if count == 0 and loaded.config.model.centre_map_seeds_in_training:  # trained with seeds
            changes["centre_map_seeds_in_training"] = False
    if threshold is not None:
        loaded.model.roi_heads.seed_threshold = threshold
        changes["centre_map_seed_threshold"] = threshold
    return with_model_settings(loaded, changes)


def parse_input_size(text: str) -> tuple[int, int]:
    """``"WxH"`` -> (width_px, height_px), each in [64, 4096] px."""
    parts = text.lower().split("x")
    if len(parts) != 2 or not all(p.strip().isdigit() for p in parts):
        raise ValueError(f"--input-size: expected WxH such as 512x384, got {text!r}")
    w, h = (int(p) for p in parts)
    for name, v in (("width", w), ("height", h)):
        if not 64 <= v <= 4096:
            raise ValueError(f"--input-size: {name} {v} px must be in [64, 4096]")
    return w, h


def with_input_size(loaded: Any, size: tuple[int, int] | None) -> Any:
    """``loaded`` with the network's input size changed, in its config and the recorded config
    (the exported graph and its contract use it; the weights are size-free convolutions)."""
    if size is None:
        return loaded
    return with_model_settings(loaded, {"input_width_px": size[0], "input_height_px": size[1]})


def main(argv: list[str]) -> int:
    args = _parser().parse_args(argv)
    if not str(args.out).endswith(".onnx"):
        print(f"nutsedge export: --out must end in .onnx, got {args.out}", file=sys.stderr)
        return 2
    try:
        import torch
    except ImportError:
        print(
            "nutsedge export: needs torch; install the train extra: pip install 'nutsedge[train]' "
            "(in a checkout: pip install -e '.[train]')",
            file=sys.stderr,
        )
        return 2
    torch.set_num_threads(max(args.threads, 1))
    from export.checkpoint_io import CheckpointReadError
    from export.onnx_export import ExportError
    from export.parity import ParityError
    from export.pipeline import export_model
    from export.wrapper import WrapError
    from train.model.config import ConfigError

    try:
        evaluation = _read_eval(args.eval_json)
        size = parse_input_size(args.input_size) if args.input_size is not None else None
        trained = with_inference_limits(
            _load(args.checkpoint, args.config),
            args.detections_per_img,
            args.box_score_thresh,
            args.box_nms_thresh,
        )
        loaded = with_rpn_proposals(trained, args.rpn_proposals)
        loaded = with_input_size(loaded, size)
        loaded = with_peak_threshold(loaded, args.peak_threshold)
        loaded = with_seed_peaks(loaded, args.seed_peaks, args.seed_threshold)
        extra = {}
        if size is not None:
            m = trained.config.model
            extra["nutsedge.trained_input_hw"] = json.dumps([m.input_height_px, m.input_width_px])
            if abs(size[0] / size[1] - m.input_width_px / m.input_height_px) > 0.02:
                print(
                    f"nutsedge export: --input-size {size[0]}x{size[1]} has another aspect ratio than the "
                    f"trained {m.input_width_px}x{m.input_height_px}; frames are letterboxed, so part "
                    "of the input stays padding",
                    file=sys.stderr,
                )
        result = export_model(
            model=loaded.model,
            config=loaded.config,
            config_dict=loaded.config_dict,
            out=args.out,
            evaluation=evaluation if evaluation is not None else loaded.evaluation,
            score_threshold=args.score_threshold,
            frame_width_px=args.frame_width_px,
            code_version=loaded.code_version,
            parity_threads=max(args.threads, 1),
            fp16_weights=args.fp16_weights,
            extra_metadata=extra,
        )
    except (CheckpointReadError, ConfigError, ExportError, ParityError, WrapError, ValueError) as exc:
        print(f"nutsedge export: {exc}", file=sys.stderr)
        return 1
    c = result.contract
    print(
        f"wrote {result.path} ({result.path.stat().st_size / 1e6:.1f} MB): input {c.input_hw[1]}x{c.input_hw[0]}, "
        f"opset {c.opset}, version {c.version}; export {result.export_s:.1f} s, parity {result.parity_s:.1f} s"
    )
    print(result.parity.summary())
    return 0
