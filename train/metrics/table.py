"""The evaluation table over a test set (paper Tables I-II): a JSON-able dict.

Classes of the R_c cases come from the ImageEval (auto-classified on synthetic data) or from a
read-back review file (train/review.py), which overrides them case by case.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Sequence
from dataclasses import asdict
from typing import Any

from train.metrics.image_eval import CASE_CLASSES, Case, EvalParams, ImageEval, jsonable
from train.metrics.rates import DensityCounts, agreement_rates, density_ratio, mean_over_images


def image_row(ev: ImageEval) -> dict[str, Any]:
    """One image's row: r_S-IoU and C_Ss (both forms), n_b, |R_a|, |R_c|, r_d counts, pairs."""
    return jsonable(
        {
            "image_id": ev.image_id,
            "n_b": ev.s_iou.n_b,
            "s_iou": ev.s_iou.normalised,
            "s_iou_literal": ev.s_iou.literal,
            "c_ss": ev.c_ss.normalised,
            "c_ss_literal": ev.c_ss.literal,
            "n_consistent": ev.n_consistent,
            "n_inconsistent": len(ev.cases),
            "r_d": density_ratio(ev.density),
            "density": asdict(ev.density),
            "pairs": [asdict(r) for r in ev.rows],
        }
    )


def aggregate(
    images: Sequence[ImageEval], *, reviewed: Sequence[Case] | None = None, params: EvalParams | None = None
) -> dict[str, Any]:
    """The set-level table as a strict-JSON dict (NaN written as null).

    r_iou_mean / c_s_mean: r̄_IoU and C̄_s of eq. (11)/(12) over the images with skeleton labels
    (n_t_S), with the normalised per-image value; the *_literal keys use the printed formula.
    r_d: pooled over the set (summed counts); r_d_image_mean: the mean of per-image r_d.
    r_a, r_fp, r_fn: from the classified cases; null while any case is unclassified (see
    "unclassified"), since a partly reviewed set would bias them.
    """
    cases = {(c.image_id, c.case_index): c for ev in images for c in ev.cases}
    for c in reviewed or ():
        key = (c.image_id, c.case_index)
        if key not in cases:
            raise ValueError(f"reviewed case {key} is not among the evaluated images' cases")
        cases[key] = c
    counts: Counter[str] = Counter(str(c.label_class) for c in cases.values())
    n_consistent = sum(ev.n_consistent for ev in images)
    unclassified = counts.get("", 0)
    rates = agreement_rates(
        n_consistent=n_consistent, n_o_fp=counts["B_o_FP"], n_o_fn=counts["B_o_FN"], n_h_fn=counts["B_h_FN"]
    )
    pooled = sum((ev.density for ev in images), DensityCounts(c_a=0, c_o=0, c_s=0, c_i=0))
    r_iou, n_ts = mean_over_images([ev.s_iou.normalised for ev in images])
    r_iou_lit, _ = mean_over_images([ev.s_iou.literal for ev in images])
    c_s, _ = mean_over_images([ev.c_ss.normalised for ev in images])
    c_s_lit, _ = mean_over_images([ev.c_ss.literal for ev in images])
    r_d_mean, _ = mean_over_images([density_ratio(ev.density) for ev in images])
    table: dict[str, Any] = {
        "n_images": len(images),
        "n_t_S": n_ts,
        "r_iou_mean": r_iou,
        "r_iou_mean_literal": r_iou_lit,
        "c_s_mean": c_s,
        "c_s_mean_literal": c_s_lit,
        "r_d": density_ratio(pooled),
        "r_d_image_mean": r_d_mean,
        "R_a": n_consistent,
        "R_c": len(cases),
        **{cls: counts.get(cls, 0) for cls in CASE_CLASSES},
        "unclassified": unclassified,
        "auto_classified": sum(c.auto for c in cases.values()),
        "N_d": rates.n_d if unclassified == 0 else None,
        "r_a": rates.r_a if unclassified == 0 else None,
        "r_fp": rates.r_fp if unclassified == 0 else None,
        "r_fn": rates.r_fn if unclassified == 0 else None,
    }
    if params is not None:
        p = asdict(params)
        p["decoder"] = asdict(params.decoder)
        table["params"] = p
    return jsonable(table)
