"""The paper's Tables I and II and its template-count study, reproduced on our data (section IV).

Table I (IV-B): training set × backbone × mask loss -> r̄_IoU and C̄_s (eq. (11)-(12)) on D_t_S.
Table II (IV-C): Algs. a-d -> r_d, r_a, r_FN, r_FP. Fig. "Affect of different number of nutsedge
and background templates": r̄_IoU and C̄_s against the number of templates of the material library.

What is built under ``--out DIR`` (every step is skipped when its output is complete)::

    data/lib_train/      procedural library (III-A.1-2): n_templates plants, n_backgrounds patches
    data/lib_test/       a held-out library from other seeds (no template or patch in common)
    data/synth/          synthetic set from lib_train: coco_sb.json (D_sb), coco_sp.json (D_sp)
    data/raw/            our stand-in for D_r: other synthetic images from lib_train, coco_r.json
                         with noisy boxes only (annotation_level "box", see BoxNoise)
    data/test/           D_t_S: synthetic images from lib_test; annotations.json (exact labels)
    data/study/t{T}_b{B}/  library and synthetic set of one template-study point
    runs/<row>/config.toml, train/ (train.training run folder), eval.json (the row is done)
    tables.json, tables.txt, templates.png

The D_r stand-in: we have no real nutsedge photos, so "raw images with human boxes" are synthetic
images whose exact boxes go through :class:`BoxNoise` (box edges moved by up to a few % of the box
size, some plants left unlabelled). The test labels are the exact synthetic ones (no label noise),
so the "human" labels B_h / S_h are the truth and the review of R_c (III-C.2) is done
automatically from the true masks and centres (train.evaluate).

Every row's model is a generated TOML under ``runs/<row>/`` derived from the study's base config
(configs/tables_*/base.toml), trained with :func:`train.training.loop.train_run` (resumable from its
checkpoints) and evaluated by running the torch model through the edge's own Detector
(letterbox, paste, skeleton decoder), so what is evaluated is what would be deployed.
"""

from __future__ import annotations

import itertools
import json
import math
import os
import time
import tomllib
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from edge.inference import Detector
from train.evaluate import PAPER_TABLE_II
from train.model.config import BACKBONES, ConfigError, check_unknown, positive, take

# --------------------------------------------------------------------------------------------
# The paper's numbers
# --------------------------------------------------------------------------------------------

PAPER_TABLE_I: dict[str, dict[str, Any]] = {
    "sb_R50_ce": {"train": "D_sb", "backbone": "R50", "loss": "CE", "r_iou_mean": 0.42, "c_s_mean": 0.75},
    "sb_R101_ce": {"train": "D_sb", "backbone": "R101", "loss": "CE", "r_iou_mean": 0.45, "c_s_mean": 0.77},
    "sp_R50_kl": {"train": "D_sp", "backbone": "R50", "loss": "KL", "r_iou_mean": 0.48, "c_s_mean": 0.81},
    "sp_R101_kl": {"train": "D_sp", "backbone": "R101", "loss": "KL", "r_iou_mean": 0.57, "c_s_mean": 0.88},
    "spr_R101_kl": {
        "train": "D_sp+D_r",
        "backbone": "R101",
        "loss": "KL",
        "r_iou_mean": 0.61,
        "c_s_mean": 0.88,
    },
}
"""Table I of the paper: mean r_IoU / mean C_s on D_t_S (MSCOCO-initialised; row 5 D_r-pretrained)."""

PAPER_TEMPLATE_STUDY: dict[str, Any] = {
    "templates": {
        "backgrounds": 96,
        "counts": (8, 129),
        "r_iou_mean": (0.529, 0.568),
        "c_s_mean": (0.777, 0.881),
    },
    "backgrounds": {"templates": 129, "counts": (12, 96), "r_iou_mean_at_12": 0.547, "c_s_mean_at_12": 0.813},
}
"""The end points the paper's text gives for its template-count figure (only those are printed)."""

TABLE_II_ROWS = {"a": "a_R101_faster", "b": "sb_R101_ce", "c": "sp_R101_kl", "d": "spr_R101_kl"}
"""Table II's algorithms are R101 models; b, c and d are the same models as Table I rows 2, 4, 5."""

# --------------------------------------------------------------------------------------------
# The study configuration (configs/tables_*/study.toml)
# --------------------------------------------------------------------------------------------

SIZES = ("smoke", "small", "paper")
_CONFIGS = Path(__file__).resolve().parents[1] / "configs"
STUDY_FILES = {
    "smoke": _CONFIGS / "tables_small" / "smoke.toml",
    "small": _CONFIGS / "tables_small" / "study.toml",
    "paper": _CONFIGS / "tables_paper" / "study.toml",
}
ROLES = ("R50", "R101")


@dataclass(frozen=True, kw_only=True)
class BoxNoise:
    """How our D_r stand-in's "human" boxes differ from the exact ones.

    Each of the four edges of a box of size w × h moves independently by a uniform offset in
    [-edge_jitter_frac, +edge_jitter_frac] × w (x edges) or × h (y edges), then is clipped to the
    image; each plant is left unlabelled with probability ``miss_prob``. Since the true box lies in
    the image, clipping only moves an edge towards its true place: every noisy edge stays within
    edge_jitter_frac × size of the true one, and x1 - x0 >= (1 - 2 edge_jitter_frac) w > 0.
    """

    edge_jitter_frac: float = 0.05
    miss_prob: float = 0.05

    def __post_init__(self) -> None:
        if not 0.0 <= self.edge_jitter_frac < 0.5:
            raise ConfigError(
                f"data.box_noise.edge_jitter_frac: must be in [0, 0.5), got {self.edge_jitter_frac}"
            )
        if not 0.0 <= self.miss_prob <= 1.0:
            raise ConfigError(f"data.box_noise.miss_prob: must be in [0, 1], got {self.miss_prob}")


@dataclass(frozen=True, kw_only=True)
class DataSpec:
    image_wh: tuple[int, int]
    """Synthetic image size, px (the procedural plants are drawn at the paper's 1200×800 scale)."""
    density_per_mpx: tuple[float, float]
    n_train: int
    """|D_sb| = |D_sp| (the same images, two label views)."""
    n_raw: int
    """Images of the D_r stand-in."""
    n_test: int
    """|D_t_S|."""
    n_templates: int
    n_backgrounds: int
    n_test_templates: int
    n_test_backgrounds: int
    patch_px: int = 320
    background_pool: int = 4
    seed: int = 0
    workers: int = 2
    box_noise: BoxNoise = field(default_factory=BoxNoise)


@dataclass(frozen=True, kw_only=True)
class StudySpec:
    name: str
    source: Path
    base_config: Path
    data: DataSpec
    backbones: dict[str, str]
    """The paper's backbone roles ("R50", "R101") -> our backbone names."""
    steps: int
    """Training steps of a single-stage row (and of row 5's second stage)."""
    stage1_steps: int
    """Steps of row 5's box-only stage on D_r (III-B.3)."""
    score_threshold: float
    eval_limit: int
    template_counts: tuple[int, ...]
    background_counts: tuple[int, ...]
    probe_steps: int
    synth_images_per_s: float
    """Assumed synthesis rate for the time estimate (benchmarks/results/synthesis.json)."""
    eval_s_per_image: float
    """Assumed evaluation cost per test image for the time estimate."""
    paper_note: str = ""


def _pair(t: Mapping[str, Any], key: str, where: str, kind: type) -> tuple[Any, Any]:
    v = take(t, key, where, list, ...)
    if len(v) != 2 or not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in v):
        raise ConfigError(f"{where}.{key}: must be a list of two numbers, got {v!r}")
    return (kind(v[0]), kind(v[1]))


def _counts(t: Mapping[str, Any], key: str, where: str) -> tuple[int, ...]:
    v = take(t, key, where, list, ...)
    if not v or not all(isinstance(x, int) and not isinstance(x, bool) and x > 0 for x in v):
        raise ConfigError(f"{where}.{key}: must be a non-empty list of ints > 0, got {v!r}")
    return tuple(v)


def _parse_data(t: Mapping[str, Any]) -> DataSpec:
    w = "data"
    ints = (
        "n_train",
        "n_raw",
        "n_test",
        "n_templates",
        "n_backgrounds",
        "n_test_templates",
        "n_test_backgrounds",
    )
    opt_ints = {"patch_px": 320, "background_pool": 4, "seed": 0, "workers": 2}
    check_unknown(t, {*ints, *opt_ints, "image_wh", "density_per_mpx", "box_noise"}, w)
    kw: dict[str, Any] = {n: take(t, n, w, int, ...) for n in ints}
    kw.update({n: take(t, n, w, int, d) for n, d in opt_ints.items()})
    for n in (*ints, "patch_px", "background_pool", "workers"):
        positive(kw[n], f"{w}.{n}")
    bn = take(t, "box_noise", w, dict, {})
    check_unknown(bn, {"edge_jitter_frac", "miss_prob"}, f"{w}.box_noise")
    noise = BoxNoise(
        edge_jitter_frac=take(bn, "edge_jitter_frac", f"{w}.box_noise", float, 0.05),
        miss_prob=take(bn, "miss_prob", f"{w}.box_noise", float, 0.05),
    )
    wh = _pair(t, "image_wh", w, int)
    if min(wh) < 64:
        raise ConfigError(f"{w}.image_wh: must be at least 64x64 px, got {wh}")
    return DataSpec(image_wh=wh, density_per_mpx=_pair(t, "density_per_mpx", w, float), box_noise=noise, **kw)


def parse_study(doc: Mapping[str, Any], *, source: Path) -> StudySpec:
    """Validate a study TOML document; every error names its key path."""
    check_unknown(doc, {"name", "base", "paper_note", "data", "rows", "templates", "estimate"}, "(top level)")
    rows = take(doc, "rows", "", dict, ...)
    check_unknown(rows, {"backbones", "steps", "stage1_steps", "score_threshold", "eval_limit"}, "rows")
    bb = take(rows, "backbones", "rows", dict, ...)
    check_unknown(bb, set(ROLES), "rows.backbones")
    backbones = {r: take(bb, r, "rows.backbones", str, ...) for r in ROLES}
    for r, b in backbones.items():
        if b not in BACKBONES:
            raise ConfigError(f"rows.backbones.{r}: must be one of {BACKBONES}, got {b!r}")
    tpl = take(doc, "templates", "", dict, ...)
    check_unknown(tpl, {"template_counts", "background_counts"}, "templates")
    est = take(doc, "estimate", "", dict, {})
    check_unknown(est, {"probe_steps", "synth_images_per_s", "eval_s_per_image"}, "estimate")
    base = source.parent / take(doc, "base", "", str, ...)
    if not base.is_file():
        raise ConfigError(f"base: {base} does not exist (a training TOML the rows are derived from)")
    spec = StudySpec(
        name=take(doc, "name", "", str, source.stem),
        source=source,
        base_config=base,
        data=_parse_data(take(doc, "data", "", dict, ...)),
        backbones=backbones,
        steps=take(rows, "steps", "rows", int, ...),
        stage1_steps=take(rows, "stage1_steps", "rows", int, ...),
        score_threshold=take(rows, "score_threshold", "rows", float, 0.5),
        eval_limit=take(rows, "eval_limit", "rows", int, 0),
        template_counts=_counts(tpl, "template_counts", "templates"),
        background_counts=_counts(tpl, "background_counts", "templates"),
        probe_steps=take(est, "probe_steps", "estimate", int, 2),
        synth_images_per_s=take(est, "synth_images_per_s", "estimate", float, 4.0),
        eval_s_per_image=take(est, "eval_s_per_image", "estimate", float, 1.0),
        paper_note=take(doc, "paper_note", "", str, ""),
    )
    for n in ("steps", "stage1_steps", "synth_images_per_s", "eval_s_per_image"):
        positive(getattr(spec, n), f"rows.{n}" if "steps" in n else f"estimate.{n}")
    positive(spec.eval_limit, "rows.eval_limit", allow_zero=True)
    positive(spec.probe_steps, "estimate.probe_steps", allow_zero=True)
    if not 0.0 <= spec.score_threshold <= 1.0:
        raise ConfigError(f"rows.score_threshold: must be in [0, 1], got {spec.score_threshold}")
    return spec


def load_study(path: str | Path) -> StudySpec:
    """Read a study TOML (configs/tables_small/study.toml, ...); errors name the file and key."""
    p = Path(path)
    try:
        doc = tomllib.loads(p.read_text())
    except FileNotFoundError as exc:
        raise ConfigError(f"{p}: no such study file") from exc
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{p}: not valid TOML ({exc})") from exc
    try:
        return parse_study(doc, source=p.resolve())
    except ConfigError as exc:
        raise ConfigError(f"{p}: {exc}") from exc


# --------------------------------------------------------------------------------------------
# The D_r stand-in: noisy boxes
# --------------------------------------------------------------------------------------------


def noisy_boxes(
    boxes_xyxy_px: npt.NDArray[np.floating],
    *,
    image_wh: tuple[int, int],
    noise: BoxNoise,
    rng: np.random.Generator,
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.int64]]:
    """Simulated human boxes (BoxNoise): (kept boxes float64 [K, 4] xyxy px, their indices [K]).

    Empty input gives empty output. The draws per box are fixed (one keep draw, four offsets), so
    a box's noise does not depend on how many boxes were dropped before it.
    """
    b = np.asarray(boxes_xyxy_px, dtype=np.float64).reshape(-1, 4)
    n = len(b)
    keep_draw = rng.random(n)
    offsets = rng.uniform(-1.0, 1.0, size=(n, 4)) * noise.edge_jitter_frac
    bw, bh = b[:, 2] - b[:, 0], b[:, 3] - b[:, 1]
    size = np.stack([bw, bh, bw, bh], axis=1)
    out = b + offsets * size
    w, h = image_wh
    out[:, [0, 2]] = out[:, [0, 2]].clip(0, w)
    out[:, [1, 3]] = out[:, [1, 3]].clip(0, h)
    kept = np.flatnonzero(keep_draw >= noise.miss_prob).astype(np.int64)
    return out[kept], kept


def write_box_view(dataset_dir: Path, out_json: Path, *, noise: BoxNoise, seed: int) -> dict[str, int]:
    """coco_r.json beside a synthetic set's annotations.json: boxes only, through BoxNoise."""
    doc = json.loads((dataset_dir / "annotations.json").read_text())
    by_image: dict[int, list[dict[str, Any]]] = {}
    for a in doc["annotations"]:
        by_image.setdefault(int(a["image_id"]), []).append(a)
    images, anns = [], []
    for im in doc["images"]:
        image_id = int(im["id"])
        mine = by_image.get(image_id, [])
        xyxy = np.array([[x, y, x + bw, y + bh] for x, y, bw, bh in (a["bbox"] for a in mine)]).reshape(-1, 4)
        rng = np.random.default_rng([seed, image_id])
        boxes, kept = noisy_boxes(xyxy, image_wh=(int(im["width"]), int(im["height"])), noise=noise, rng=rng)
        images.append({**im, "annotation_level": "box"})
        for box, k in zip(boxes, kept, strict=True):
            x0, y0, x1, y1 = (float(v) for v in box)
            anns.append(
                {
                    "id": mine[int(k)]["id"],
                    "image_id": image_id,
                    "category_id": mine[int(k)]["category_id"],
                    "bbox": [round(x0, 2), round(y0, 2), round(x1 - x0, 2), round(y1 - y0, 2)],
                    "area": round((x1 - x0) * (y1 - y0), 2),
                    "iscrowd": 0,
                }
            )
    info = {
        **doc.get("info", {}),
        "description": "D_r stand-in: synthetic images, noisy boxes (train/tables.py)",
    }
    info["box_noise"] = {
        "edge_jitter_frac": noise.edge_jitter_frac,
        "miss_prob": noise.miss_prob,
        "seed": seed,
    }
    _write_json(
        out_json, {"info": info, "images": images, "annotations": anns, "categories": doc["categories"]}
    )
    return {"images": len(images), "boxes": len(anns), "true_boxes": len(doc["annotations"])}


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


@dataclass(frozen=True, kw_only=True)
class DataPaths:
    sb_json: Path
    sp_json: Path
    r_json: Path
    test_json: Path
    n_train: int
    n_raw: int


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
# Data
# --------------------------------------------------------------------------------------------

DONE = ".tables_done"
"""Marker file written into a folder once the step that fills it has finished."""


def _write_json(path: Path, doc: Any) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps(doc, indent=1))
    os.replace(tmp, path)


def _done(folder: Path) -> bool:
    return (folder / DONE).is_file()


def _mark_done(folder: Path, info: Mapping[str, Any]) -> None:
    _write_json(folder / DONE, dict(info))


def build_library(folder: Path, *, n_templates: int, n_backgrounds: int, seed: int, patch_px: int) -> None:
    """A procedural library; with one seed, templates / patches are the same whatever the counts
    (SeedSequence.spawn), so a smaller study library is a subset of a larger one."""
    if _done(folder):
        return
    from train.materials.library import library_sigma_px, save_library
    from train.materials.procedural import procedural_materials

    templates, backgrounds = procedural_materials(
        n_templates=n_templates, n_backgrounds=n_backgrounds, seed=seed, patch_px=patch_px
    )
    save_library(
        folder,
        templates,
        backgrounds,
        sigma_px=library_sigma_px(templates),
        meta={"kind": "procedural", "seed": seed},
    )
    _mark_done(folder, {"templates": n_templates, "backgrounds": n_backgrounds, "seed": seed})


def build_synth(folder: Path, library: Path, *, n_images: int, seed: int, data: DataSpec) -> None:
    if _done(folder):
        return
    from train.synth.dataset import SynthConfig, synth_dataset
    from train.synth.recombine import RecombineParams

    cfg = SynthConfig(
        n_images=n_images,
        size_wh=data.image_wh,
        seed=seed,
        recombine=RecombineParams(density_per_mpx=data.density_per_mpx),
        background_pool=data.background_pool,
        workers=data.workers,
    )
    summary = synth_dataset(library, folder, cfg, progress=False)
    _mark_done(folder, summary)


def data_paths(study: StudySpec, out: Path) -> DataPaths:
    """Where :func:`build_data` puts the data sets under ``out``."""
    root = out / "data"
    return DataPaths(
        sb_json=root / "synth" / "coco_sb.json",
        sp_json=root / "synth" / "coco_sp.json",
        r_json=root / "raw" / "coco_r.json",
        test_json=root / "test" / "annotations.json",
        n_train=study.data.n_train,
        n_raw=study.data.n_raw,
    )


def build_data(study: StudySpec, out: Path, log: Callable[[str], None]) -> DataPaths:
    """Libraries, D_sb/D_sp, the D_r stand-in and D_t_S (skipped where already complete).

    Seeds: the test library is drawn from ``seed + 1000`` (no template or patch in common with
    the training library); D_sp, D_r and D_t_S images from ``seed``, ``seed + 1``, ``seed + 2``."""
    d, root = study.data, out / "data"
    seeds = {
        "lib_train": d.seed,
        "lib_test": d.seed + 1000,
        "synth": d.seed,
        "raw": d.seed + 1,
        "test": d.seed + 2,
    }
    t0 = time.monotonic()
    build_library(
        root / "lib_train",
        n_templates=d.n_templates,
        n_backgrounds=d.n_backgrounds,
        seed=seeds["lib_train"],
        patch_px=d.patch_px,
    )
    build_library(
        root / "lib_test",
        n_templates=d.n_test_templates,
        n_backgrounds=d.n_test_backgrounds,
        seed=seeds["lib_test"],
        patch_px=d.patch_px,
    )
    build_synth(root / "synth", root / "lib_train", n_images=d.n_train, seed=seeds["synth"], data=d)
    build_synth(root / "raw", root / "lib_train", n_images=d.n_raw, seed=seeds["raw"], data=d)
    r_json = root / "raw" / "coco_r.json"
    if not r_json.is_file():
        info = write_box_view(root / "raw", r_json, noise=d.box_noise, seed=seeds["raw"])
        log(
            f"D_r stand-in: {info['boxes']} noisy boxes of {info['true_boxes']} plants on {info['images']} images"
        )
    build_synth(root / "test", root / "lib_test", n_images=d.n_test, seed=seeds["test"], data=d)
    log(f"data ready in {root} ({time.monotonic() - t0:.1f} s)")
    return data_paths(study, out)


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
    is off. train may not import export; this is the few lines of EdgeExportModule it needs.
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
    _write_json(eval_path, result)
    log(f"{row_dir.name}: trained in {t_train:.0f} s, evaluated in {result['eval_s']:.0f} s")
    return result


# --------------------------------------------------------------------------------------------
# Time estimate
# --------------------------------------------------------------------------------------------


def probe_seconds_per_step(doc: Mapping[str, Any], *, steps: int, tmp_dir: Path) -> float:
    """Time ``steps`` training steps (after one warm-up) of the config in ``doc`` on drawn images
    at its input size on the device training will use: the seconds a step costs here, now."""
    import torch

    from train.model.builders import build_model
    from train.training.config import load_config
    from train.training.loop import forward_losses, resolve_precision

    tmp_dir.mkdir(parents=True, exist_ok=True)
    p = tmp_dir / "probe.toml"
    p.write_text(dumps_toml(doc))
    cfg = load_config(p)
    if cfg.train.num_threads:
        torch.set_num_threads(cfg.train.num_threads)
    torch.manual_seed(0)
    device = "cuda" if torch.cuda.is_available() else "cpu"
    model = build_model(cfg.model).train().to(device)
    amp, _ = resolve_precision(cfg.train.precision, device)
    h, w = cfg.model.input_height_px, cfg.model.input_width_px
    images = [torch.rand(3, h, w) for _ in range(cfg.train.batch_size)]
    box = torch.tensor([[w * 0.2, h * 0.2, w * 0.6, h * 0.7], [w * 0.5, h * 0.1, w * 0.9, h * 0.5]])
    masks = torch.zeros(2, h, w, dtype=torch.uint8)
    for i, b in enumerate(box.int().tolist()):
        masks[i, b[1] : b[3], b[0] : b[2]] = 1
    target = {
        "boxes": box,
        "labels": torch.ones(2, dtype=torch.int64),
        "has_mask": torch.tensor(True),
        "masks": masks,
    }
    opt = torch.optim.SGD([q for q in model.parameters() if q.requires_grad], lr=1e-4)
    times = []
    for _ in range(steps + 1):
        t0 = time.perf_counter()
        loss, _ = forward_losses(
            model,
            images,
            [dict(target) for _ in images],
            parts=("backbone", "rpn", "box_head", "mask_head"),
            device=device,
            amp_dtype=amp,
        )
        opt.zero_grad()
        loss.backward()
        opt.step()
        if device == "cuda":
            torch.cuda.synchronize()
        times.append(time.perf_counter() - t0)
    return float(np.median(times[1:])) if steps else times[0]


@dataclass(frozen=True, kw_only=True)
class Estimate:
    seconds_per_step: dict[str, float]
    train_s: float
    synth_s: float
    eval_s: float

    @property
    def total_s(self) -> float:
        return self.train_s + self.synth_s + self.eval_s

    def text(self) -> str:
        per = ", ".join(f"{k} {v:.2f} s/step" for k, v in self.seconds_per_step.items())
        return (
            f"time estimate: {self.total_s / 60:.1f} min = training {self.train_s / 60:.1f} min (probe: {per}) "
            f"+ synthesis {self.synth_s / 60:.1f} min + evaluation {self.eval_s / 60:.1f} min "
            "(steps still to run × probed s/step; the CPU's other load at probe time is included)"
        )


# --------------------------------------------------------------------------------------------
# Formatting and the plot
# --------------------------------------------------------------------------------------------


def _fmt(v: Any, pct: bool = False) -> str:
    if v is None:
        return "-"
    if isinstance(v, float) and not math.isfinite(v):
        return "NaN"
    return f"{100 * v:.1f}%" if pct else f"{v:.2f}"


def format_table_i(results: Mapping[str, Mapping[str, Any]], backbones: Mapping[str, str]) -> str:
    lines = [
        "Table I: mean r_IoU / mean C_s on D_t_S (ours | paper)",
        f"{'train':<9} {'backbone':<30} {'loss':<4} {'r_IoU':>6} {'C_s':>6} | {'r_IoU':>6} {'C_s':>6}",
    ]
    for row in TABLE_I_ROWS:
        t = results.get(row.key, {}).get("table")
        p = PAPER_TABLE_I[row.key]
        ours = ("missing", "") if t is None else (_fmt(t.get("r_iou_mean")), _fmt(t.get("c_s_mean")))
        bb = f"{row.role} -> {backbones[row.role]}"
        lines.append(
            f"{row.train:<9} {bb:<30} {row.loss:<4} {ours[0]:>6} {ours[1]:>6} | {p['r_iou_mean']:>6.2f} {p['c_s_mean']:>6.2f}"
        )
    return "\n".join(lines)


def format_table_ii(results: Mapping[str, Mapping[str, Any]]) -> str:
    lines = [
        "Table II: r_d, r_a, r_FN, r_FP on D_t_S (ours | paper)",
        f"{'alg':<3} {'loss':<4} {'train':<9} {'r_d':>6} {'r_a':>6} {'r_FN':>6} {'r_FP':>6} | {'r_d':>6} {'r_a':>6} {'r_FN':>6} {'r_FP':>6}",
    ]
    for alg, key in TABLE_II_ROWS.items():
        t = results.get(key, {}).get("table")
        p = PAPER_TABLE_II[alg]
        if t is None:
            ours = ["missing", "", "", ""]
        else:
            ours = [_fmt(t.get("r_d")), *(_fmt(t.get(k), pct=True) for k in ("r_a", "r_fn", "r_fp"))]
        paper = [_fmt(p["r_d"]), *(_fmt(p[k], pct=True) for k in ("r_a", "r_fn", "r_fp"))]
        lines.append(
            f"{alg:<3} {p['loss']:<4} {p['train']:<9} "
            + " ".join(f"{x:>6}" for x in ours)
            + " | "
            + " ".join(f"{x:>6}" for x in paper)
        )
    return "\n".join(lines)


def format_template_study(points: Sequence[Mapping[str, Any]]) -> str:
    lines = ["Template study: mean r_IoU / mean C_s on D_t_S vs library size (ours)"]
    lines.append(f"{'templates':>9} {'backgrounds':>11} {'r_IoU':>6} {'C_s':>6}")
    for p in points:
        lines.append(
            f"{p['templates']:>9} {p['backgrounds']:>11} {_fmt(p['r_iou_mean']):>6} {_fmt(p['c_s_mean']):>6}"
        )
    pt, pb = PAPER_TEMPLATE_STUDY["templates"], PAPER_TEMPLATE_STUDY["backgrounds"]
    lines.append(
        f"paper: templates {pt['counts'][0]} -> {pt['counts'][1]} (backgrounds {pt['backgrounds']}): r_IoU "
        f"{pt['r_iou_mean'][0]:.3f} -> {pt['r_iou_mean'][1]:.3f}, C_s {pt['c_s_mean'][0]:.3f} -> {pt['c_s_mean'][1]:.3f}; "
        f"backgrounds {pb['counts'][0]} (templates {pb['templates']}): r_IoU {pb['r_iou_mean_at_12']:.3f}, "
        f"C_s {pb['c_s_mean_at_12']:.3f}, rising towards the {pb['counts'][1]}-background values"
    )
    return "\n".join(lines)


def differences(study: StudySpec) -> str:
    """The plain statement of what differs from the paper's experiment."""
    d = study.data
    base = tomllib.loads(study.base_config.read_text())
    m = base.get("model", {})
    init = base.get("init", {}).get("weights_path", "")
    lines = [
        "What differs from the paper:",
        f"- data: no real photos. Nutsedge plants and turf are procedural renderings (train/materials/procedural.py); "
        f"the training library has {d.n_templates} templates / {d.n_backgrounds} background patches "
        f"(paper: 129 / 96 hand-cut from real photos). |D_sb| = |D_sp| = {d.n_train} synthetic images (paper: 4750).",
        f"- D_r: a stand-in of {d.n_raw} synthetic images from the training library with noisy boxes "
        f"(each edge moved by up to ±{100 * d.box_noise.edge_jitter_frac:.0f}% of the box size, "
        f"{100 * d.box_noise.miss_prob:.0f}% of plants unlabelled), not 5400 real photos with human boxes.",
        f"- D_t_S: {d.n_test} synthetic images from a held-out library ({d.n_test_templates} templates, "
        f"{d.n_test_backgrounds} patches, other seeds); its labels are the exact synthetic ones (no label noise), "
        "and the review of R_c is automatic from the true masks and centres (paper: 150 real images, human labels, human review).",
        f"- backbones: R50 -> {study.backbones['R50']}, R101 -> {study.backbones['R101']}.",
        f"- scale: images {d.image_wh[0]}x{d.image_wh[1]} px, model input {m.get('input_width_px')}x{m.get('input_height_px')} "
        f"(paper: 1200x800); {study.steps} steps per row (row 5: {study.stage1_steps} box-only steps on D_r first), "
        f"batch {base.get('train', {}).get('batch_size')}.",
        "- initialisation: "
        + (
            f"{init}"
            if init
            else "random weights (nothing is downloaded here); the paper starts from MSCOCO weights"
        )
        + ".",
        f"- template study: templates {list(study.template_counts)} at {max(study.background_counts)} backgrounds, "
        f"backgrounds {list(study.background_counts)} at {max(study.template_counts)} templates "
        "(paper: 8 -> 129 at 96, 12 -> 96 at 129); recipe of Table I row 4 (D_sp, KL).",
    ]
    if study.paper_note:
        lines.append(f"- {study.paper_note}")
    return "\n".join(lines)


_CURVE_COLOURS_BGR = {"r_iou_mean": (200, 90, 30), "c_s_mean": (40, 40, 210)}


def _panel(
    img: npt.NDArray[np.uint8],
    x0: int,
    y0: int,
    w: int,
    h: int,
    xs: Sequence[int],
    series: Mapping[str, Sequence[float | None]],
    title: str,
) -> None:
    import cv2

    cv2.rectangle(img, (x0, y0), (x0 + w, y0 + h), (0, 0, 0), 1)
    cv2.putText(img, title, (x0, y0 - 10), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
    lx = [math.log2(x) for x in xs]
    lo, hi = (min(lx), max(lx)) if len(lx) > 1 and max(lx) > min(lx) else (min(lx) - 1, min(lx) + 1)

    def px(xv: float, yv: float) -> tuple[int, int]:
        return (int(x0 + 20 + (xv - lo) / (hi - lo) * (w - 40)), int(y0 + h - yv * h))

    for yv in (0.0, 0.25, 0.5, 0.75, 1.0):
        y = int(y0 + h - yv * h)
        cv2.line(img, (x0, y), (x0 + 5, y), (0, 0, 0), 1)
        cv2.putText(
            img, f"{yv:.2f}", (x0 - 40, y + 4), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1, cv2.LINE_AA
        )
    for xv, n in zip(lx, xs, strict=True):
        x = px(xv, 0.0)[0]
        cv2.line(img, (x, y0 + h), (x, y0 + h - 5), (0, 0, 0), 1)
        cv2.putText(
            img, str(n), (x - 8, y0 + h + 16), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1, cv2.LINE_AA
        )
    for name, ys in series.items():
        colour = _CURVE_COLOURS_BGR[name]
        pts = [
            px(xv, float(yv)) for xv, yv in zip(lx, ys, strict=True) if yv is not None and math.isfinite(yv)
        ]
        for a, b in itertools.pairwise(pts):
            cv2.line(img, a, b, colour, 2, cv2.LINE_AA)
        for p in pts:
            cv2.circle(img, p, 4, colour, -1, cv2.LINE_AA)


def plot_template_study(
    points: Sequence[Mapping[str, Any]], out_png: Path, *, fixed_backgrounds: int, fixed_templates: int
) -> Path:
    """Two panels drawn with cv2: metrics vs number of nutsedge templates (backgrounds fixed) and
    vs number of background templates (templates fixed); x on a log2 axis."""
    import cv2

    img = np.full((420, 900, 3), 255, np.uint8)
    for i, (key, fixed_key, fixed, label) in enumerate(
        (
            ("templates", "backgrounds", fixed_backgrounds, "nutsedge templates"),
            ("backgrounds", "templates", fixed_templates, "background templates"),
        )
    ):
        sel = sorted((p for p in points if p[fixed_key] == fixed), key=lambda p: p[key])
        xs = [int(p[key]) for p in sel]
        if not xs:
            continue
        series = {k: [p[k] for p in sel] for k in _CURVE_COLOURS_BGR}
        _panel(img, 70 + i * 440, 60, 360, 300, xs, series, f"vs {label} ({fixed_key} = {fixed})")
    for j, (name, colour) in enumerate(_CURVE_COLOURS_BGR.items()):
        label = "mean r_IoU" if name == "r_iou_mean" else "mean C_s"
        cv2.line(img, (70 + j * 200, 400), (100 + j * 200, 400), colour, 2)
        cv2.putText(
            img, label, (106 + j * 200, 404), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1, cv2.LINE_AA
        )
    out_png.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(out_png), img):
        raise OSError(f"{out_png}: could not write the plot")
    return out_png


# --------------------------------------------------------------------------------------------
# The whole command
# --------------------------------------------------------------------------------------------

PARTS = ("table1", "table2", "templates")


def template_points(study: StudySpec) -> list[tuple[int, int]]:
    """(templates, backgrounds) of the study: each template count at the largest background
    count, each background count at the largest template count; no duplicates."""
    nt, nb = max(study.template_counts), max(study.background_counts)
    pts = [(t, nb) for t in sorted(study.template_counts)] + [
        (nt, b) for b in sorted(study.background_counts)
    ]
    return list(dict.fromkeys(pts))


class TablesError(RuntimeError):
    """The command cannot go on (an output folder from another study, ...)."""


@dataclass(frozen=True, kw_only=True)
class Job:
    """One model to train and evaluate: its run folder, config document and, for a template-study
    point, the library and synthetic set it needs first."""

    key: str
    row: Row
    doc: dict[str, Any]
    study_point: tuple[int, int] | None = None


def plan_jobs(
    study: StudySpec, out: Path, only: Sequence[str]
) -> tuple[list[Job], dict[tuple[int, int], str]]:
    """The models the asked parts need (each once: Table II's b-d are Table I's rows 2, 4, 5, and
    the template-study point equal to the main library is Table I's row 4) and, per study point,
    the key of the model that gives it."""
    base = tomllib.loads(study.base_config.read_text())
    paths = data_paths(study, out)

    def doc_for(row: Row, p: DataPaths) -> dict[str, Any]:
        return row_config_doc(
            base,
            row,
            backbone=study.backbones[row.role],
            paths=p,
            steps=study.steps,
            stage1_steps=study.stage1_steps,
        )

    rows: list[Row] = []
    if "table1" in only:
        rows += TABLE_I_ROWS
    if "table2" in only:
        rows += [r for r in (ALG_A, *TABLE_I_ROWS) if r.key in TABLE_II_ROWS.values()]
    points = template_points(study) if "templates" in only else []
    main_point = (study.data.n_templates, study.data.n_backgrounds)
    sp_row = TABLE_I_ROWS[3]
    if main_point in points:
        rows.append(sp_row)
    jobs = [Job(key=r.key, row=r, doc=doc_for(r, paths)) for r in dict.fromkeys(rows)]
    point_keys: dict[tuple[int, int], str] = {}
    for nt, nb in points:
        if (nt, nb) == main_point:
            point_keys[(nt, nb)] = sp_row.key
            continue
        key = f"study_t{nt}_b{nb}"
        point_keys[(nt, nb)] = key
        sdir = out / "data" / "study" / f"t{nt}_b{nb}" / "synth"
        sp = DataPaths(
            sb_json=sdir / "coco_sb.json",
            sp_json=sdir / "coco_sp.json",
            r_json=paths.r_json,
            test_json=paths.test_json,
            n_train=study.data.n_train,
            n_raw=study.data.n_raw,
        )
        jobs.append(Job(key=key, row=sp_row, doc=doc_for(sp_row, sp), study_point=(nt, nb)))
    return jobs, point_keys


def estimate_time(study: StudySpec, out: Path, jobs: Sequence[Job]) -> Estimate:
    """Training: the steps of every unfinished model × a probed s/step of its backbone; synthesis
    and evaluation: the images still to make / evaluate × the study's assumed rates."""
    per: dict[str, float] = {}
    train_s = 0.0
    todo = [j for j in jobs if not (out / "runs" / j.key / "eval.json").is_file()]
    for j in todo:
        k = f"{j.doc['model']['backbone']}/{j.row.architecture}"
        if k not in per:
            per[k] = probe_seconds_per_step(j.doc, steps=study.probe_steps, tmp_dir=out / "probe")
        train_s += per[k] * sum(s["max_steps"] for s in j.doc["stages"])
    d, root = study.data, out / "data"
    sets = [(root / "synth", d.n_train), (root / "raw", d.n_raw), (root / "test", d.n_test)]
    sets += [
        (root / "study" / f"t{nt}_b{nb}" / "synth", d.n_train)
        for nt, nb in (j.study_point for j in jobs if j.study_point)
    ]
    n_synth = sum(n for folder, n in sets if not _done(folder))
    return Estimate(
        seconds_per_step=per,
        train_s=train_s,
        synth_s=n_synth / study.synth_images_per_s,
        eval_s=len(todo) * (study.eval_limit or d.n_test) * study.eval_s_per_image,
    )


def run_tables(
    study: StudySpec,
    out: Path,
    *,
    only: Sequence[str] = PARTS,
    resume: bool = False,
    progress: bool = True,
    log: Callable[[str], None] = print,
) -> dict[str, Any]:
    """Print the time estimate, build the data, train and evaluate every model the asked parts
    need (finished ones are skipped, unfinished ones resume from their checkpoints), write
    tables.json and tables.txt (and templates.png); returns what tables.json holds."""
    import cv2

    cv2.setNumThreads(1)
    out.mkdir(parents=True, exist_ok=True)
    stamp = out / "study.json"
    study_doc = {
        "name": study.name,
        "source": str(study.source),
        "study": tomllib.loads(study.source.read_text()),
    }
    if stamp.is_file():
        old = json.loads(stamp.read_text())
        if old.get("study") != study_doc["study"]:
            raise TablesError(
                f"{out} holds the results of another study ({old.get('source')}); use a new --out"
            )
        if not resume:
            raise TablesError(
                f"{out} already has results; pass --resume to continue it or choose a new --out"
            )
    _write_json(stamp, study_doc)
    jobs, point_keys = plan_jobs(study, out, only)
    finished = sum((out / "runs" / j.key / "eval.json").is_file() for j in jobs)
    log(f"{study.name}: {len(jobs)} models, {finished} already finished")
    if study.probe_steps and finished < len(jobs):
        log(estimate_time(study, out, jobs).text())
    paths = build_data(study, out, log)
    d = study.data
    for j in jobs:
        if j.study_point is not None:
            nt, nb = j.study_point
            sdir = out / "data" / "study" / f"t{nt}_b{nb}"
            build_library(sdir / "lib", n_templates=nt, n_backgrounds=nb, seed=d.seed, patch_px=d.patch_px)
            build_synth(sdir / "synth", sdir / "lib", n_images=d.n_train, seed=d.seed, data=d)

    results: dict[str, dict[str, Any]] = {}
    for j in jobs:
        results[j.key] = run_row(
            out / "runs" / j.key,
            j.doc,
            test_json=paths.test_json,
            score_threshold=study.score_threshold,
            eval_limit=study.eval_limit,
            progress=progress,
            log=log,
        )

    text = []
    if "table1" in only:
        text.append(format_table_i(results, study.backbones))
    if "table2" in only:
        text.append(format_table_ii(results))
    study_points: list[dict[str, Any]] = []
    for (nt, nb), key in point_keys.items():
        t = results[key]["table"]
        study_points.append(
            {
                "templates": nt,
                "backgrounds": nb,
                "row": key,
                "r_iou_mean": t.get("r_iou_mean"),
                "c_s_mean": t.get("c_s_mean"),
            }
        )
    if study_points:
        text.append(format_template_study(study_points))
        png = plot_template_study(
            study_points,
            out / "templates.png",
            fixed_backgrounds=max(study.background_counts),
            fixed_templates=max(study.template_counts),
        )
        text.append(f"plot: {png}")
    diff = differences(study)
    text.append(diff)
    report = "\n\n".join(text)
    doc_out: dict[str, Any] = {
        "study": study.name,
        "rows": {k: {kk: vv for kk, vv in v.items() if kk != "skipped"} for k, v in results.items()},
        "table_i": {
            r.key: {
                "ours": _pick(results.get(r.key), ("r_iou_mean", "c_s_mean")),
                "paper": PAPER_TABLE_I[r.key],
            }
            for r in TABLE_I_ROWS
            if "table1" in only
        },
        "table_ii": {
            a: {
                "row": k,
                "ours": _pick(results.get(k), ("r_d", "r_a", "r_fn", "r_fp")),
                "paper": PAPER_TABLE_II[a],
            }
            for a, k in TABLE_II_ROWS.items()
            if "table2" in only
        },
        "template_study": {"points": study_points, "paper": PAPER_TEMPLATE_STUDY},
        "differences": diff,
        "skipped_rows": sorted(k for k, v in results.items() if v.get("skipped")),
    }
    _write_json(out / "tables.json", doc_out)
    (out / "tables.txt").write_text(report + "\n")
    log(report)
    return doc_out


def _pick(result: Mapping[str, Any] | None, keys: Sequence[str]) -> dict[str, Any] | None:
    if result is None:
        return None
    t = result["table"]
    return {k: t.get(k) for k in keys}
