"""The paper's numbers, and the study configuration (configs/tables_*/study.toml)."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from edge.toml_config import read_toml
from train.model.config import BACKBONES, ConfigError, check_unknown, positive, take
from train.synth.appearance import load_appearance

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
_CONFIGS = Path(__file__).resolve().parents[2] / "configs"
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
    appearance: str = "paper"
    """Appearance randomisation of the training sets D_sb / D_sp and D_r (a preset of
    train.synth.appearance.PRESETS or a TOML file, relative to the study file; "paper": none, the
    paper's images)."""
    test_appearance: str = "paper"
    """The same for the test set D_t_S (default "paper": the paper's test images)."""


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


def _appearance_spec(value: str, study_dir: Path) -> str:
    """A preset name (or any value not naming a .toml file) as it is; a TOML file's path resolved
    against the study file's folder."""
    if not value.endswith(".toml"):
        return value
    path = Path(value)
    return str(path if path.is_absolute() else (study_dir / path).resolve())


def _parse_data(t: Mapping[str, Any], study_dir: Path) -> DataSpec:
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
    check_unknown(
        t, {*ints, *opt_ints, "image_wh", "density_per_mpx", "box_noise", "appearance", "test_appearance"}, w
    )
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
    for key in ("appearance", "test_appearance"):
        kw[key] = _appearance_spec(take(t, key, w, str, "paper"), study_dir)
        try:
            load_appearance(kw[key])
        except (ValueError, OSError) as exc:
            raise ConfigError(f"{w}.{key}: {exc}") from exc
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
        data=_parse_data(take(doc, "data", "", dict, ...), source.parent),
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
    doc = read_toml(p, what="study file")
    try:
        return parse_study(doc, source=p.resolve())
    except ConfigError as exc:
        raise ConfigError(f"{p}: {exc}") from exc
