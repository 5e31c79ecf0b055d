"""The loop: two stages, resume reproduces the uninterrupted losses, SIGTERM, logs, CLI."""

from __future__ import annotations

import json
import os
import signal
import tomllib
from pathlib import Path

import cv2
import pytest
import torch

from train.cli_train import main as train_main
from train.model.builders import build_model
from train.training.checkpoint import latest_checkpoint, load_checkpoint
from train.training.config import RunConfig, parse_config
from train.training.loop import seed_everything, train_run
from train.training.toy_dataset import write_toy_coco

CONFIGS = Path(__file__).resolve().parents[2] / "configs"
torch.set_num_threads(2)


def tiny_run(tmp_path: Path, *, epochs: tuple[int, int] = (2, 1), checkpoint_every: int = 100) -> RunConfig:
    doc = tomllib.loads((CONFIGS / "tiny_test.toml").read_text())
    box = write_toy_coco(tmp_path / "box", n_images=4, width_px=160, height_px=120, level="box", seed=1)
    skel = write_toy_coco(
        tmp_path / "skel", n_images=4, width_px=160, height_px=120, level="skeleton", seed=2
    )
    doc["stages"][0]["train_json"] = str(box)
    doc["stages"][0]["epochs"] = epochs[0]
    doc["stages"][1]["train_json"] = str(skel)
    doc["stages"][1]["val_json"] = str(skel)
    doc["stages"][1]["epochs"] = epochs[1]
    doc["train"]["checkpoint_every_steps"] = checkpoint_every
    return parse_config(doc, base_dir=tmp_path)


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[float]]:
    tmp = tmp_path_factory.mktemp("full")
    cfg = tiny_run(tmp)
    result = train_run(cfg, tmp / "run", progress=False)
    assert not result.interrupted and result.position.global_step == 6
    return tmp, result.losses


def test_two_stage_run_writes_its_outputs(uninterrupted: tuple[Path, list[float]]) -> None:
    tmp, losses = uninterrupted
    run = tmp / "run"
    rows = [json.loads(x) for x in (run / "losses.jsonl").read_text().splitlines()]
    assert [r["step"] for r in rows] == list(range(1, 7))
    assert [r["stage"] for r in rows] == ["boxes"] * 4 + ["masks"] * 2
    assert all(r["loss_mask"] == 0.0 for r in rows[:4]) and all(r["loss_mask"] > 0 for r in rows[4:])
    assert [r["loss"] for r in rows] == pytest.approx(losses)
    plot = cv2.imread(str(run / "losses.png"))
    assert plot is not None and plot.shape[2] == 3 and plot.std() > 5
    val = [json.loads(x) for x in (run / "val.jsonl").read_text().splitlines()]
    assert len(val) == 1 and {"precision", "recall", "mask_iou"} <= set(val[0])
    ckpt = load_checkpoint(latest_checkpoint(run))  # type: ignore[arg-type]
    assert len(ckpt["data_digest"]) == 64 and ckpt["code_version"]
    assert ckpt["config"]["model"]["backbone"] == "resnet18_fpn"
    assert {"python", "numpy", "torch"} <= set(ckpt["rng"][0])
    assert (run / "model_final.pt").is_file()


def test_stage1_leaves_mask_head_untouched(tmp_path: Path) -> None:
    cfg = tiny_run(tmp_path, epochs=(1, 1))
    result = train_run(cfg, tmp_path / "run", progress=False, stop_after_steps=2)  # stage 1 = 2 steps
    assert result.interrupted and result.position.stage == 1
    after_stage1 = load_checkpoint(latest_checkpoint(tmp_path / "run"))["model"]  # type: ignore[arg-type]
    seed_everything(cfg.seed)
    init = build_model(cfg.model).state_dict()
    mask_keys = [k for k in init if k.startswith("roi_heads.mask_")]
    assert mask_keys and all(torch.equal(after_stage1[k], init[k]) for k in mask_keys)
    assert not torch.equal(after_stage1["rpn.head.conv.0.0.weight"], init["rpn.head.conv.0.0.weight"])
    train_run(cfg, tmp_path / "run", progress=False, resume=True)
    final = torch.load(tmp_path / "run" / "model_final.pt", weights_only=False)["model"]
    assert any(not torch.equal(final[k], init[k]) for k in mask_keys)


@pytest.mark.parametrize("stop_after", [1, 4])  # mid-epoch of stage 1; stage boundary
def test_resume_reproduces_the_uninterrupted_losses(
    tmp_path: Path, uninterrupted: tuple[Path, list[float]], stop_after: int
) -> None:
    _, want = uninterrupted
    cfg = tiny_run(tmp_path)
    first = train_run(cfg, tmp_path / "run", progress=False, stop_after_steps=stop_after)
    assert first.interrupted and first.position.global_step == stop_after
    rest = train_run(cfg, tmp_path / "run", progress=False, resume=True)
    got = first.losses + rest.losses
    assert got == pytest.approx(want, rel=1e-5, abs=1e-6), (got, want)
    rows = [json.loads(x) for x in (tmp_path / "run" / "losses.jsonl").read_text().splitlines()]
    assert [r["step"] for r in rows] == list(range(1, 7))


def test_sigterm_checkpoints_and_stops(tmp_path: Path) -> None:
    cfg = tiny_run(tmp_path)

    def kill_at_two(step: int, _: dict[str, float]) -> None:
        if step == 2:
            os.kill(os.getpid(), signal.SIGTERM)

    result = train_run(cfg, tmp_path / "run", progress=False, on_step=kill_at_two)
    assert result.interrupted and result.position.global_step == 2
    assert load_checkpoint(latest_checkpoint(tmp_path / "run"))["position"]["global_step"] == 2  # type: ignore[arg-type]
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL or callable(signal.getsignal(signal.SIGTERM))


def test_resume_with_a_changed_config_is_refused(tmp_path: Path) -> None:
    cfg = tiny_run(tmp_path)
    train_run(cfg, tmp_path / "run", progress=False, stop_after_steps=1)
    other = tiny_run(tmp_path, epochs=(3, 1))
    from train.training.checkpoint import CheckpointError

    with pytest.raises(CheckpointError, match="different config"):
        train_run(other, tmp_path / "run", progress=False, resume=True)


def test_cli_trains_resumes_and_reports_bad_configs(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    cfg = tiny_run(tmp_path, epochs=(1, 1))
    toml = tmp_path / "c.toml"
    s0, s1 = cfg.stages
    text = (CONFIGS / "tiny_test.toml").read_text()
    text = text.replace('"../data/tiny/box/coco.json"', json.dumps(s0.train_json[0]))
    text = text.replace('"../data/tiny/skeleton/coco.json"', json.dumps(s1.train_json[0]))
    toml.write_text(text)
    run = tmp_path / "cli_run"
    assert (
        train_main(["--config", str(toml), "--run-dir", str(run), "--max-steps", "1", "--no-progress"]) == 0
    )
    assert train_main(["--resume", str(run), "--no-progress"]) == 0
    assert "finished at step 4" in capsys.readouterr().err
    toml.write_text(text.replace('backbone = "resnet18_fpn"', 'backbone = "r34"'))
    assert train_main(["--config", str(toml), "--run-dir", str(run)]) == 2
    assert "model.backbone: must be one of" in capsys.readouterr().err
    assert train_main([]) == 2


def test_a_non_finite_loss_stops_before_the_step_and_names_the_last_good_checkpoint(tmp_path: Path) -> None:
    from dataclasses import replace

    from train.training.loop import TrainingError

    cfg = tiny_run(tmp_path, epochs=(3, 1), checkpoint_every=1)
    wild = replace(cfg.stages[0], lr=1e30, warmup_steps=0)  # AdamW moves every weight by ~lr: overflow
    cfg = replace(cfg, stages=(wild, cfg.stages[1]), train=replace(cfg.train, grad_clip_norm=0.0))
    with pytest.raises(TrainingError, match="non-finite training values") as err:
        train_run(cfg, tmp_path / "run", progress=False)
    last = latest_checkpoint(tmp_path / "run")
    assert last is not None and str(last) in str(err.value)
    assert "no weight was changed" in str(err.value) and "--resume" in str(err.value)
    saved = load_checkpoint(last)["model"]
    assert all(torch.isfinite(v).all() for v in saved.values() if v.is_floating_point())


def test_lr_mult_by_prefix_gives_those_parameters_their_own_lr_and_a_typo_is_refused(tmp_path: Path) -> None:
    import dataclasses

    from train.training.step import TrainingError, make_optimizer

    cfg = tiny_run(tmp_path)
    model = build_model(cfg.model)
    stage = dataclasses.replace(
        cfg.stages[0], lr=1e-3, backbone_lr_mult=0.5, lr_mult_by_prefix={"rpn.head": 4.0}
    )
    opt, _ = make_optimizer(model, stage, total_steps=10)
    lr_of = {id(p): g["lr"] for g in opt.param_groups for p in g["params"]}
    for name, p in model.named_parameters():
        want = 4e-3 if name.startswith("rpn.head") else 5e-4 if name.startswith("backbone.") else 1e-3
        assert lr_of[id(p)] == pytest.approx(want), name
    with pytest.raises(TrainingError, match=r"\['rpn.haed'\]"):
        make_optimizer(model, dataclasses.replace(stage, lr_mult_by_prefix={"rpn.haed": 4.0}), total_steps=10)


def test_a_run_saved_before_a_setting_existed_still_resumes(tmp_path: Path) -> None:
    cfg = tiny_run(tmp_path)
    run = tmp_path / "run"
    train_run(cfg, run, progress=False, stop_after_steps=1)
    ckpt = latest_checkpoint(run)
    assert ckpt is not None
    payload = torch.load(ckpt, map_location="cpu", weights_only=False)
    for s in payload["config"]["stages"]:
        del s["lr_mult_by_prefix"]  # as written before the key was added
    torch.save(payload, ckpt)
    rest = train_run(cfg, run, progress=False, resume=True)
    assert not rest.interrupted and rest.position.global_step > 1
