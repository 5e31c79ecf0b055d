"""The models of the tables: rows, their generated training configs, and training and
evaluating one (through the edge's own Detector)."""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from edge.inference import Detector
from train.model.config import ConfigError
from train.tables.data import DataPaths, write_json

# --------------------------------------------------------------------------------------------
# Rows and their generated training configs
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, kw_only=True)
class Row:
    key: str
    """Run folder name, e.g. "sp_R101_kl"."""
    train: str
    """The paper's name of the training set: "D_sb", "D_sp", "D_sp+D_r", "D_r"."""
    role: str
    """"R50" or "R101"."""
    loss: str
    """"CE" or "KL" (the paper's label; Alg. a's is CE, a Faster R-CNN has no mask loss)."""
    architecture: str
    two_stage: bool = False


TABLE_I_ROWS = (
    Row(key="sb_R50_ce", train="D_sb", role="R50", loss="CE", architecture="mask_rcnn"),
    Row(key="sb_R101_ce", train="D_sb", role="R101", loss="CE", architecture="mask_rcnn"),
    Row(key="sp_R50_kl", train="D_sp", role="R50", loss="KL", architecture="mask_rcnn"),
    Row(key="sp_R101_kl", train="D_sp", role="R101", loss="KL", architecture="mask_rcnn"),
    Row(
        key="spr_R101_kl", train="D_sp+D_r", role="R101", loss="KL", architecture="mask_rcnn", two_stage=True
    ),
)
ALG_A = Row(key="a_R101_faster", train="D_r", role="R101", loss="CE", architecture="faster_rcnn")


def row_datasets(row: Row, paths: DataPaths) -> tuple[list[Path], int]:
    """(train JSONs, image count) of a row's main stage."""
    if row.train == "D_sb":
        return [paths.sb_json], paths.n_train
    if row.train == "D_sp":
        return [paths.sp_json], paths.n_train
    if row.train == "D_sp+D_r":
        return [paths.sp_json, paths.r_json], paths.n_train + paths.n_raw
    if row.train == "D_r":
        return [paths.r_json], paths.n_raw
    raise ValueError(f"unknown training set {row.train!r}")


def _stage_template(base: Mapping[str, Any], name: str) -> dict[str, Any]:
    for s in base.get("stages", []):
        if s.get("name") == name:
            return dict(s)
    raise ConfigError(f"stages: the base config needs a [[stages]] table named {name!r} (a template)")


def _stage(
    template: Mapping[str, Any], *, jsons: Sequence[Path], n_images: int, steps: int, batch: int
) -> dict[str, Any]:
    per_epoch = n_images // batch
    if per_epoch < 1:
        raise ConfigError(
            f"{n_images} training images is fewer than one batch ({batch}); raise the data sizes"
        )
    s = dict(template)
    s["train_json"] = [str(p) for p in jsons]
    s["max_steps"] = steps
    s["epochs"] = max(1, math.ceil(steps / per_epoch))
    return s


def row_config_doc(
    base: Mapping[str, Any],
    row: Row,
    *,
    backbone: str,
    paths: DataPaths,
    steps: int,
    stage1_steps: int,
) -> dict[str, Any]:
    """A training-config document for ``row``: the base's [model]/[init]/[train] with the row's
    architecture, mask loss and backbone, and stages built from the base's stage templates:
    "single" (all parts, one stage: rows 1-4 and Alg. a) or "boxes" then "masks" (row 5, III-B.3:
    stage 1 on D_r trains backbone, RPN and box head; stage 2 on D_sp ∪ D_r)."""
    doc = {k: (dict(v) if isinstance(v, Mapping) else v) for k, v in base.items() if k != "stages"}
    model = dict(doc.get("model", {}))
    model["architecture"] = row.architecture
    model["mask_loss"] = row.loss.lower()
    model["backbone"] = backbone
    doc["model"] = model
    batch = int(doc.get("train", {}).get("batch_size", 2))
    jsons, n = row_datasets(row, paths)
    if row.two_stage:
        doc["stages"] = [
            _stage(
                _stage_template(base, "boxes"),
                jsons=[paths.r_json],
                n_images=paths.n_raw,
                steps=stage1_steps,
                batch=batch,
            ),
            _stage(_stage_template(base, "masks"), jsons=jsons, n_images=n, steps=steps, batch=batch),
        ]
    else:
        doc["stages"] = [
            _stage(_stage_template(base, "single"), jsons=jsons, n_images=n, steps=steps, batch=batch)
        ]
    return doc


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if not math.isfinite(v):
            raise ValueError(f"TOML cannot hold {v}")
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)  # a JSON string is a valid TOML basic string
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {type(v).__name__} {v!r} as a TOML value")


def dumps_toml(doc: Mapping[str, Any]) -> str:
    """TOML text for a training-config document (scalars, arrays, tables, arrays of tables);
    ``tomllib.loads(dumps_toml(d)) == d`` for such documents."""
    lines = [
        f"{k} = {_toml_value(v)}"
        for k, v in doc.items()
        if not isinstance(v, (Mapping, list))
        or (isinstance(v, list) and not (v and isinstance(v[0], Mapping)))
    ]
    for k, v in doc.items():
        if isinstance(v, Mapping):
            lines += ["", f"[{k}]", *(f"{kk} = {_toml_value(vv)}" for kk, vv in v.items())]
        elif isinstance(v, list) and v and isinstance(v[0], Mapping):
            for item in v:
                lines += ["", f"[[{k}]]", *(f"{kk} = {_toml_value(vv)}" for kk, vv in item.items())]
    return "\n".join(lines) + "\n"


# --------------------------------------------------------------------------------------------
# Training and evaluation of one row
# --------------------------------------------------------------------------------------------


class TorchDetector(Detector):
    """A trained torch model behind the edge's Detector (letterbox, paste, mask NMS).

    ``run`` is GeneralizedRCNN.forward without its final ``transform.postprocess``: the model's
    own normalisation and padding (FixedSizeTransform), backbone, RPN and RoI heads, so boxes
    come in input pixels and ``masks`` stay per RoI (FloatTensor[N, 1, M, M], the sigmoid of
    the predicted class's mask logits, eq. (6)'s P_o) — the outputs of the export contract. The
    RoI heads' own mask-IoU suppression (model.mask_nms_thresh) runs inside, so the Detector's
    is off; it does not use a centre map's peaks: evaluate a model with a map through its ONNX
    export, as the edge runs it. train may not import export; this is the few lines of
    EdgeExportModule it needs.
    """

    runtime_name = "torch"

    def __init__(
        self, *, model: Any, input_hw: tuple[int, int], score_threshold: float, device: str = "cpu"
    ) -> None:
        self.model = model.eval().to(device)
        self.device = device
        self.input_hw = input_hw
        self.score_threshold = score_threshold
        self.mask_nms_iou = None

    def run(self, x: npt.NDArray[np.float32]) -> dict[str, npt.NDArray[np.floating]]:
        import torch

        with torch.inference_mode():
            images, _ = self.model.transform([torch.from_numpy(x[0]).to(self.device)])
            features = self.model.backbone(images.tensors)
            proposals, _ = self.model.rpn(images, features)
            detections, _ = self.model.roi_heads(features, proposals, images.image_sizes)
        d = detections[0]
        out = {k: d[k].float().cpu().numpy() for k in ("boxes", "scores", "labels") if k in d}
        if "masks" in d:
            out["mask_probs"] = d["masks"].float().cpu().numpy()
        if "centres" in d:
            out["centres"] = d["centres"].float().cpu().numpy()
        return out


def load_final_model(run_dir: Path) -> tuple[Any, Any]:
    """(model in eval mode, RunConfig) from a finished run's model_final.pt."""
    import torch

    from train.model.builders import build_model
    from train.training.config import config_from_dict

    payload = torch.load(run_dir / "model_final.pt", map_location="cpu", weights_only=False)
    cfg = config_from_dict(payload["config"])
    model = build_model(cfg.model)
    model.load_state_dict(payload["model"], strict=True)
    return model.eval(), cfg


def run_row(
    row_dir: Path,
    doc: Mapping[str, Any],
    *,
    test_json: Path,
    score_threshold: float,
    eval_limit: int,
    progress: bool,
    log: Callable[[str], None],
) -> dict[str, Any]:
    """Train (or resume) and evaluate one row; returns its eval.json content. A row whose
    eval.json exists is skipped (the marker of a finished row)."""
    eval_path = row_dir / "eval.json"
    if eval_path.is_file():
        result: dict[str, Any] = json.loads(eval_path.read_text())
        result["skipped"] = True
        return result
    import torch

    from train.evaluate import evaluate
    from train.training.checkpoint import latest_checkpoint
    from train.training.config import load_config
    from train.training.distributed import init_distributed
    from train.training.loop import train_run

    ctx = init_distributed()  # one process: CUDA if there is one, else the CPU
    row_dir.mkdir(parents=True, exist_ok=True)
    cfg_path = row_dir / "config.toml"
    cfg_path.write_text(dumps_toml(doc))
    cfg = load_config(cfg_path)
    run_dir = row_dir / "train"
    t0 = time.monotonic()
    if not (run_dir / "model_final.pt").is_file():
        res = train_run(
            cfg, run_dir, ctx=ctx, resume=latest_checkpoint(run_dir) is not None, progress=progress
        )
        if res.interrupted:
            raise KeyboardInterrupt(f"{row_dir.name}: training interrupted; run again with --resume")
    t_train = time.monotonic() - t0
    model, cfg = load_final_model(run_dir)
    threads = torch.get_num_threads()
    det = TorchDetector(
        model=model,
        input_hw=(cfg.model.input_height_px, cfg.model.input_width_px),
        score_threshold=score_threshold,
        device=ctx.device,
    )
    t1 = time.monotonic()
    ev = evaluate(det.infer, test_json, limit=eval_limit)
    table = dict(ev.table)
    if not cfg.model.has_mask:  # Alg. a has no mask branch: skeleton metrics do not exist (paper: "-")
        for k in ("r_iou_mean", "c_s_mean", "r_a", "r_fn", "r_fp"):
            table[k] = None
    result = {
        "row": row_dir.name,
        "config": str(cfg_path),
        "steps": sum(s.max_steps for s in cfg.stages),
        "train_s": round(t_train, 1),
        "eval_s": round(time.monotonic() - t1, 1),
        "torch_threads": threads,
        "device": ctx.device,
        "table": table,
    }
    write_json(eval_path, result)
    log(f"{row_dir.name}: trained in {t_train:.0f} s, evaluated in {result['eval_s']:.0f} s")
    return result
