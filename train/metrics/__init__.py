"""Evaluation metrics of the paper, III-C and IV, eq. (7)-(12): pure functions over arrays.

- region.py: I_S / I_o (eq. (7)) and r_IoU (eq. (8))
- skeleton_similarity.py: rasterised skeletons, d_{S_h} (eq. (9)) and C_s (eq. (10))
- matching.py: one-to-one B_h ↔ B_o pairing
- rates.py: r_S-IoU / C_Ss (eq. (11)-(12)), r_d, r_a, r_FP, r_FN (IV-C)
- image_eval.py: one image: pairs, R_a / R_c, auto-review from ground truth
- table.py: the set-level table as a JSON-able dict
"""

from train.metrics.image_eval import (
    CASE_CLASSES,
    Case,
    EvalParams,
    HumanPlant,
    ImageEval,
    ModelPlant,
    PairRow,
    TruePlant,
    auto_classify,
    evaluate_image,
    jsonable,
)
from train.metrics.matching import box_iou_matrix, match_boxes
from train.metrics.rates import (
    AgreementRates,
    DensityCounts,
    Weighted,
    agreement_rates,
    density_counts,
    density_ratio,
    mean_over_images,
    size_weighted,
)
from train.metrics.region import paste, region_iou, threshold_region
from train.metrics.skeleton_similarity import (
    as_pixels,
    nearest_distance_px,
    rasterise_segments,
    skeleton_similarity,
    skeleton_size_px,
)
from train.metrics.table import aggregate, image_row

__all__ = [
    "CASE_CLASSES",
    "AgreementRates",
    "Case",
    "DensityCounts",
    "EvalParams",
    "HumanPlant",
    "ImageEval",
    "ModelPlant",
    "PairRow",
    "TruePlant",
    "Weighted",
    "aggregate",
    "agreement_rates",
    "as_pixels",
    "auto_classify",
    "box_iou_matrix",
    "density_counts",
    "density_ratio",
    "evaluate_image",
    "image_row",
    "jsonable",
    "match_boxes",
    "mean_over_images",
    "nearest_distance_px",
    "paste",
    "rasterise_segments",
    "region_iou",
    "size_weighted",
    "skeleton_similarity",
    "skeleton_size_px",
    "threshold_region",
]
