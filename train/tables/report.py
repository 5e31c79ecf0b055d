"""Formatting the tables against the paper's, what differs from its experiment, and the
template-study plot."""

from __future__ import annotations

import itertools
import math
import tomllib
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from train.evaluate import PAPER_TABLE_II
from train.tables.rows import TABLE_I_ROWS
from train.tables.study import PAPER_TABLE_I, PAPER_TEMPLATE_STUDY, TABLE_II_ROWS, StudySpec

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
