"""``nutsedge tables``: plan the models the asked parts need, build the data, train and
evaluate each (resumable), and write tables.json / tables.txt / templates.png."""

from __future__ import annotations

import json
import tomllib
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from train.evaluate import PAPER_TABLE_II
from train.tables.data import (
    DataPaths,
    build_data,
    build_library,
    build_synth,
    data_paths,
    is_done,
    write_json,
)
from train.tables.estimate import Estimate, probe_seconds_per_step
from train.tables.report import (
    differences,
    format_table_i,
    format_table_ii,
    format_template_study,
    plot_template_study,
)
from train.tables.rows import ALG_A, TABLE_I_ROWS, Row, row_config_doc, run_row
from train.tables.study import PAPER_TABLE_I, PAPER_TEMPLATE_STUDY, TABLE_II_ROWS, StudySpec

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
    n_synth = sum(n for folder, n in sets if not is_done(folder))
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
    out = out.resolve()  # the rows' configs name their data by absolute path: a relative --out broke them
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
    write_json(stamp, study_doc)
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
    write_json(out / "tables.json", doc_out)
    (out / "tables.txt").write_text(report + "\n")
    log(report)
    return doc_out


def _pick(result: Mapping[str, Any] | None, keys: Sequence[str]) -> dict[str, Any] | None:
    if result is None:
        return None
    t = result["table"]
    return {k: t.get(k) for k in keys}
