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

Modules: ``study`` (the paper's numbers, the study TOML), ``data`` (libraries and data sets),
``rows`` (the models and their training configs; training and evaluating one), ``estimate`` (the
time estimate), ``report`` (tables, differences, plot), ``run`` (the whole command).

Every row's model is a generated TOML under ``runs/<row>/`` derived from the study's base config
(configs/tables_*/base.toml), trained with :func:`train.training.loop.train_run` (resumable from its
checkpoints) and evaluated by running the torch model through the edge's own Detector
(letterbox, paste, skeleton decoder), so what is evaluated is what would be deployed.
"""

from __future__ import annotations

from train.tables.data import DataPaths, build_data, data_paths, noisy_boxes, write_box_view
from train.tables.estimate import Estimate, probe_seconds_per_step
from train.tables.report import differences, format_table_i, format_table_ii, format_template_study
from train.tables.rows import ALG_A, TABLE_I_ROWS, Row, dumps_toml, row_config_doc, run_row
from train.tables.run import PARTS, Job, TablesError, estimate_time, plan_jobs, run_tables, template_points
from train.tables.study import (
    PAPER_TABLE_I,
    PAPER_TEMPLATE_STUDY,
    STUDY_FILES,
    TABLE_II_ROWS,
    BoxNoise,
    DataSpec,
    StudySpec,
    load_study,
    parse_study,
)

__all__ = [
    "ALG_A",
    "PAPER_TABLE_I",
    "PAPER_TEMPLATE_STUDY",
    "PARTS",
    "STUDY_FILES",
    "TABLE_II_ROWS",
    "TABLE_I_ROWS",
    "BoxNoise",
    "DataPaths",
    "DataSpec",
    "Estimate",
    "Job",
    "Row",
    "StudySpec",
    "TablesError",
    "build_data",
    "data_paths",
    "differences",
    "dumps_toml",
    "estimate_time",
    "format_table_i",
    "format_table_ii",
    "format_template_study",
    "load_study",
    "noisy_boxes",
    "parse_study",
    "plan_jobs",
    "probe_seconds_per_step",
    "row_config_doc",
    "run_row",
    "run_tables",
    "template_points",
    "write_box_view",
]
