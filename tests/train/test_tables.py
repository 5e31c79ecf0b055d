"""``nutsedge tables`` (train/tables/): the smoke size end to end, resume, the D_r box-noise model,
the generated row configs and the template-study plan."""

from __future__ import annotations

import math
import os
import tomllib
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
import torch

from train.cli_tables import main as tables_main
from train.model.config import ConfigError
from train.tables import (
    ALG_A,
    PAPER_TABLE_I,
    STUDY_FILES,
    TABLE_I_ROWS,
    TABLE_II_ROWS,
    BoxNoise,
    DataPaths,
    TablesError,
    dumps_toml,
    load_study,
    noisy_boxes,
    plan_jobs,
    row_config_doc,
    run_tables,
    template_points,
)
from train.training.config import load_config

SMOKE = load_study(STUDY_FILES["smoke"])


def _in_unit_or_none(v: Any) -> bool:
    return v is None or (isinstance(v, float) and 0.0 <= v <= 1.0)


@pytest.fixture(scope="module")
def smoke_out(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Path, dict[str, Any]]]:
    """One smoke run for the module (train_run sets torch's thread count; it is restored after),
    given a relative --out as a user types it (the rows' configs once joined it to their own
    folder and found no data)."""
    threads = torch.get_num_threads()
    parent = tmp_path_factory.mktemp("tables")
    cwd = Path.cwd()
    os.chdir(parent)
    try:
        doc = run_tables(SMOKE, Path("smoke"), progress=False, log=lambda _: None)
    finally:
        os.chdir(cwd)
        torch.set_num_threads(threads)
    yield parent / "smoke", doc


def test_smoke_produces_both_tables_and_the_study(smoke_out: tuple[Path, dict[str, Any]]) -> None:
    out, doc = smoke_out
    assert set(doc["table_i"]) == {r.key for r in TABLE_I_ROWS}
    for key, row in doc["table_i"].items():
        ours = row["ours"]
        # The test set has plants, so n_t_S > 0 and both means are defined (a missed plant counts 0).
        assert isinstance(ours["r_iou_mean"], float) and 0.0 <= ours["r_iou_mean"] <= 1.0, (key, ours)
        assert isinstance(ours["c_s_mean"], float) and 0.0 <= ours["c_s_mean"] <= 1.0, (key, ours)
        assert row["paper"] == PAPER_TABLE_I[key]
    assert set(doc["table_ii"]) == set("abcd")
    for alg, row in doc["table_ii"].items():
        ours = row["ours"]
        # r_d is null (NaN) only when a model outputs no box; smoke keeps every detection.
        assert ours["r_d"] is None or ours["r_d"] >= 0.0, (alg, ours)
        for k in ("r_a", "r_fn", "r_fp"):
            assert _in_unit_or_none(ours[k]), (alg, k, ours)
    # Alg. a is a Faster R-CNN: no skeletons, so r_a / r_FN / r_FP do not exist (the paper's "-").
    assert doc["table_ii"]["a"]["ours"]["r_a"] is None and doc["table_ii"]["a"]["row"] == ALG_A.key
    # b, c, d are the very models of Table I rows 2, 4, 5 (trained once).
    assert doc["rows"][TABLE_II_ROWS["c"]] == doc["rows"]["sp_R101_kl"]
    text = (out / "tables.txt").read_text()
    for paper_figure in ("0.42", "0.61", "22.71", "3.01", "97.1%", "4.4%"):
        assert paper_figure in text, paper_figure
    assert "What differs from the paper" in text and "mobilenet_v3_large_fpn" in text
    points = doc["template_study"]["points"]
    assert {(p["templates"], p["backgrounds"]) for p in points} == set(template_points(SMOKE))
    assert all(_in_unit_or_none(p["r_iou_mean"]) and _in_unit_or_none(p["c_s_mean"]) for p in points)
    png = cv2.imread(str(out / "templates.png"))
    assert png is not None and png.shape[2] == 3 and (png < 250).any()
    # Every row's generated config is a valid training config for that row.
    cfg = load_config(out / "runs" / "spr_R101_kl" / "config.toml")
    assert cfg.stages[0].train_parts == ("backbone", "rpn", "box_head") and len(cfg.stages) == 2
    assert load_config(out / "runs" / "a_R101_faster" / "config.toml").model.architecture == "faster_rcnn"


def test_resume_skips_finished_rows_and_reevaluates_only_what_is_missing(
    smoke_out: tuple[Path, dict[str, Any]],
) -> None:
    out, doc = smoke_out
    rows = sorted(doc["rows"])
    stamps = {k: (out / "runs" / k / "eval.json").stat().st_mtime_ns for k in rows}
    with pytest.raises(TablesError, match="--resume"):
        run_tables(SMOKE, out, progress=False, log=lambda _: None)
    again = run_tables(SMOKE, out, resume=True, progress=False, log=lambda _: None)
    assert again["skipped_rows"] == rows
    assert {k: (out / "runs" / k / "eval.json").stat().st_mtime_ns for k in rows} == stamps
    assert again["table_i"] == doc["table_i"]
    # A row whose evaluation is missing is evaluated again; its finished training is not re-run.
    victim = out / "runs" / "sb_R50_ce"
    losses = (victim / "train" / "losses.jsonl").read_text()
    (victim / "eval.json").unlink()
    (victim / "train" / "model_final.pt").unlink()  # training resumes from its last checkpoint
    third = run_tables(SMOKE, out, resume=True, progress=False, log=lambda _: None)
    assert third["skipped_rows"] == [k for k in rows if k != "sb_R50_ce"]
    assert (victim / "train" / "losses.jsonl").read_text() == losses  # no step was run again
    assert third["table_i"]["sb_R50_ce"] == doc["table_i"]["sb_R50_ce"]


def test_cli_resumes_a_finished_folder_and_refuses_another_study(
    smoke_out: tuple[Path, dict[str, Any]], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out, _ = smoke_out
    assert tables_main(["--size", "smoke", "--out", str(out), "--resume", "--quiet", "--only", "table2"]) == 0
    printed = capsys.readouterr().out
    assert "Table II" in printed and "Table I:" not in printed and "18.91" in printed
    other = tmp_path / "other.toml"
    other.write_text(
        SMOKE.source.read_text()
        .replace("n_test = 2", "n_test = 3")
        .replace('"smoke_base.toml"', f'"{SMOKE.base_config}"')
    )
    assert tables_main(["--study", str(other), "--out", str(out), "--resume"]) == 1
    assert "another study" in capsys.readouterr().err


def test_box_noise_moves_edges_within_the_stated_bounds() -> None:
    rng = np.random.default_rng(0)
    w, h = 1200, 800
    x0 = rng.uniform(0, w - 50, 2000)
    y0 = rng.uniform(0, h - 50, 2000)
    boxes = np.stack(
        [
            x0,
            y0,
            np.minimum(x0 + rng.uniform(5, 400, 2000), w),
            np.minimum(y0 + rng.uniform(5, 300, 2000), h),
        ],
        1,
    )
    noise = BoxNoise(edge_jitter_frac=0.08, miss_prob=0.1)
    out, kept = noisy_boxes(boxes, image_wh=(w, h), noise=noise, rng=np.random.default_rng(1))
    ref = boxes[kept]
    bw, bh = ref[:, 2] - ref[:, 0], ref[:, 3] - ref[:, 1]
    size = np.stack([bw, bh, bw, bh], 1)
    rel = np.abs(out - ref) / size
    assert (rel <= noise.edge_jitter_frac + 1e-9).all()
    # uniform in [-j, j]: mean |offset| = j / 2 (a little less where clipping pulled an edge back)
    assert 0.4 * noise.edge_jitter_frac < rel.mean() <= 0.5 * noise.edge_jitter_frac + 1e-3, rel.mean()
    assert (out[:, 2] - out[:, 0] >= (1 - 2 * noise.edge_jitter_frac) * size[:, 0] - 1e-9).all()
    assert (out[:, [0, 2]] >= 0).all() and (out[:, [0, 2]] <= w).all() and (out[:, [1, 3]] <= h).all()
    dropped = 1 - len(kept) / len(boxes)
    assert abs(dropped - noise.miss_prob) < 4 * math.sqrt(noise.miss_prob * 0.9 / len(boxes)), dropped
    exact, all_kept = noisy_boxes(
        boxes, image_wh=(w, h), noise=BoxNoise(edge_jitter_frac=0, miss_prob=0), rng=rng
    )
    assert np.array_equal(exact, boxes) and len(all_kept) == len(boxes)
    empty, none = noisy_boxes(np.zeros((0, 4)), image_wh=(w, h), noise=noise, rng=rng)
    assert empty.shape == (0, 4) and none.shape == (0,)
    with pytest.raises(ConfigError, match="edge_jitter_frac"):
        BoxNoise(edge_jitter_frac=0.5)
    with pytest.raises(ConfigError, match="miss_prob"):
        BoxNoise(miss_prob=1.5)


def test_row_configs_round_trip_and_follow_the_row(tmp_path: Path) -> None:
    base = tomllib.loads(SMOKE.base_config.read_text())
    assert tomllib.loads(dumps_toml(base)) == base
    paths = DataPaths(
        sb_json=tmp_path / "sb.json",
        sp_json=tmp_path / "sp.json",
        r_json=tmp_path / "r.json",
        test_json=tmp_path / "t.json",
        n_train=10,
        n_raw=6,
    )
    for row in (*TABLE_I_ROWS, ALG_A):
        doc = row_config_doc(base, row, backbone="resnet18_fpn", paths=paths, steps=7, stage1_steps=3)
        p = tmp_path / f"{row.key}.toml"
        p.write_text(dumps_toml(doc))
        cfg = load_config(p)
        assert cfg.model.architecture == row.architecture and cfg.model.mask_loss == row.loss.lower()
        assert [s.max_steps for s in cfg.stages] == ([3, 7] if row.two_stage else [7])
        last = cfg.stages[-1]
        want = {"D_sb": ["sb"], "D_sp": ["sp"], "D_sp+D_r": ["sp", "r"], "D_r": ["r"]}[row.train]
        assert [Path(j).stem for j in last.train_json] == want
        n = {"D_sb": 10, "D_sp": 10, "D_sp+D_r": 16, "D_r": 6}[row.train]
        assert last.epochs * (n // cfg.train.batch_size) >= last.max_steps  # max_steps binds


def test_plans_train_each_model_once() -> None:
    jobs, points = plan_jobs(SMOKE, Path("/nonexistent"), ("table2",))
    assert sorted(j.key for j in jobs) == sorted(TABLE_II_ROWS.values()) and not points
    jobs, points = plan_jobs(SMOKE, Path("/nonexistent"), ("table1", "table2", "templates"))
    keys = [j.key for j in jobs]
    assert len(keys) == len(set(keys)) == 6 + len(template_points(SMOKE)) - 1
    main = (SMOKE.data.n_templates, SMOKE.data.n_backgrounds)
    assert points[main] == "sp_R101_kl"  # the study point equal to the main library reuses row 4
    small = load_study(STUDY_FILES["small"])
    assert template_points(small) == [(8, 16), (16, 16), (32, 16), (64, 16), (64, 4), (64, 8)]


def test_study_errors_name_the_key(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    text = SMOKE.source.read_text().replace('"smoke_base.toml"', f'"{SMOKE.base_config}"')
    bad.write_text(text.replace('R101 = "resnet18_fpn"', 'R101 = "r34"'))
    with pytest.raises(ConfigError, match=r"rows\.backbones\.R101"):
        load_study(bad)
    bad.write_text(text.replace("n_test = 2", "n_test = 0"))
    with pytest.raises(ConfigError, match=r"data\.n_test"):
        load_study(bad)
    bad.write_text(text.replace("miss_prob = 0.05", "miss_prob = 2.0"))
    with pytest.raises(ConfigError, match=r"miss_prob"):
        load_study(bad)


def test_a_study_can_randomise_the_training_appearance(tmp_path: Path) -> None:
    """``[data] appearance``: D_sb / D_sp drawn with a train.synth.appearance preset (each image's
    labels record the values drawn), the test set with its own (default: the paper's images)."""
    from train.tables.data import build_library, build_synth

    text = SMOKE.source.read_text().replace('"smoke_base.toml"', f'"{SMOKE.base_config}"')
    study = tmp_path / "randomised.toml"
    study.write_text(text.replace("workers = 1\n", 'workers = 1\nappearance = "randomised"\n'))
    spec = load_study(study)
    assert spec.data.appearance == "randomised" and spec.data.test_appearance == "paper"
    study.write_text(text.replace("workers = 1\n", 'workers = 1\nappearance = "glossy"\n'))
    with pytest.raises(ConfigError, match=r"data\.appearance"):
        load_study(study)
    (tmp_path / "looks").mkdir()
    (tmp_path / "looks" / "mine.toml").write_text('[appearance]\npreset = "randomised"\ngain = [0.9, 1.1]\n')
    study.write_text(text.replace("workers = 1\n", 'workers = 1\ntest_appearance = "looks/mine.toml"\n'))
    mine = load_study(study).data.test_appearance
    assert Path(mine) == (tmp_path / "looks" / "mine.toml").resolve()  # relative to the study file
    study.write_text(text.replace("workers = 1\n", 'workers = 1\ntest_appearance = "looks/none.toml"\n'))
    with pytest.raises(ConfigError, match=r"data\.test_appearance"):
        load_study(study)
    study.write_text(text.replace("workers = 1\n", 'workers = 1\nappearance = "glossy"\n'))
    with pytest.raises(ConfigError, match=r"data\.appearance: .*'glossy' is neither"):  # as written
        load_study(study)
    lib = tmp_path / "lib"
    build_library(lib, n_templates=3, n_backgrounds=1, seed=0, patch_px=128)
    for name, preset in (("rand", spec.data.appearance), ("paper", spec.data.test_appearance)):
        build_synth(tmp_path / name, lib, n_images=2, seed=1, data=spec.data, appearance=preset)
    rand = (tmp_path / "rand" / "annotations.json").read_text()
    paper = (tmp_path / "paper" / "annotations.json").read_text()
    assert '"appearance"' in rand and '"appearance"' not in paper


def test_every_shipped_study_file_loads() -> None:
    """configs/tables_*/ study files (those with a [rows] table) parse, their appearance files
    found relative to them: a moved or renamed file fails here, not an hour into a study."""
    from train.synth.appearance import PRESETS

    root = Path(__file__).parents[2] / "configs"
    studies = [p for p in sorted(root.glob("tables_*/*.toml")) if "rows" in tomllib.loads(p.read_text())]
    assert {"edge.toml", "randomised.toml", "study.toml"} <= {p.name for p in studies}
    for path in studies:
        spec = load_study(path)
        for look in (spec.data.appearance, spec.data.test_appearance):
            assert look in PRESETS or Path(look).is_file(), (path, look)
