"""``nutsedge export`` as the lead registers it: export.cli:main(argv) -> int."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import onnx
import pytest
import torch

from edge.inference import InferenceEngine
from export.checkpoint_io import load_trained
from export.cli import main


@pytest.fixture()
def run_dir(tmp_path: Path, tiny_cfg: Any) -> Path:
    """A training run folder with a checkpoint written by train/training/checkpoint.py."""
    from train.model.builders import build_model
    from train.training.checkpoint import Position, save_checkpoint

    torch.set_num_threads(1)
    cfg = tiny_cfg
    torch.manual_seed(0)
    model = build_model(cfg.model)
    opt = torch.optim.SGD(model.parameters(), lr=1e-3)
    save_checkpoint(
        tmp_path / "run",
        model=model,
        optimizer=opt,
        scheduler=torch.optim.lr_scheduler.LambdaLR(opt, lambda _: 1.0),
        scaler_state=None,
        position=Position(),
        config=cfg.to_dict(),
        data_digest="test",
        code_version="test",
    )
    return tmp_path / "run"


def test_export_a_run_folder(
    run_dir: Path, tmp_path: Path, tiny_cfg: Any, capsys: pytest.CaptureFixture[str]
) -> None:
    evaluation = tmp_path / "eval.json"
    evaluation.write_text(json.dumps({"R_a": 0.81, "score_threshold": 0.35}))
    out = tmp_path / "m.onnx"
    argv = [str(run_dir), "--out", str(out), "--eval-json", str(evaluation), "--score-threshold", "0.6"]
    rc = main([*argv, "--fp16-weights"])
    assert rc == 0, capsys.readouterr().err
    assert "wrote" in capsys.readouterr().out
    engine = InferenceEngine(model_path=out, threads=1)
    assert engine.contract.evaluation == {"R_a": 0.81, "score_threshold": 0.35}
    assert engine.contract.score_threshold == 0.6  # the flag wins over the evaluation's
    assert engine.contract.config_digest != ""
    assert engine.contract.extra["nutsedge.weights_storage"] == "fp16"
    fp16_init = [t for t in onnx.load(str(out)).graph.initializer if t.data_type == onnx.TensorProto.FLOAT16]
    assert fp16_init, "the weights should be stored as fp16"
    loaded = load_trained(run_dir)
    assert loaded.config.model == tiny_cfg.model


def test_bad_inputs_fail_with_a_message(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main([str(tmp_path / "nope.pt"), "--out", str(tmp_path / "m.onnx")]) == 1
    assert "no such checkpoint" in capsys.readouterr().err
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a pickle")
    assert main([str(junk), "--out", str(tmp_path / "m.onnx")]) == 1
    assert "not a readable torch checkpoint" in capsys.readouterr().err
    assert main([str(junk), "--out", str(tmp_path / "m.txt")]) == 2
    assert "must end in .onnx" in capsys.readouterr().err
    not_ours = tmp_path / "state.pt"
    torch.save({"weights": 1}, not_ours)
    assert main([str(not_ours), "--out", str(tmp_path / "m.onnx")]) == 1
    assert "not a nutsedge training checkpoint" in capsys.readouterr().err


def test_the_detection_cap_and_score_floor_can_be_set_for_inference(
    run_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A denser field needs more detections a frame than training's cap: the export sets it (and
    the mask head's score floor) in the graph and in the contract."""
    out = tmp_path / "dense.onnx"
    rc = main([str(run_dir), "--out", str(out), "--detections-per-img", "3", "--box-score-thresh", "0.0"])
    assert rc == 0, capsys.readouterr().err
    engine = InferenceEngine(model_path=out, threads=1, score_threshold=0.0)
    post = json.loads(engine.contract.extra["nutsedge.postprocess"])
    assert post["detections_per_img"] == 3 and post["box_score_thresh_in_graph"] == 0.0
    from export.scenes import scene_frame

    res = engine.infer(scene_frame((96, 128), seed=1, n_plants=6).rgb)
    assert len(res.instances) == 3  # random weights fill any cap at score floor 0
    assert main([str(run_dir), "--out", str(tmp_path / "x.onnx"), "--detections-per-img", "0"]) == 1
    assert "--detections-per-img: in [1, 100]" in capsys.readouterr().err


def test_the_input_size_can_be_changed_at_export(
    run_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """--input-size exports the same weights at another size: the graph's input, the contract
    (and so the edge's letterbox) and the recorded config follow it; bad sizes are refused."""
    out = tmp_path / "small.onnx"
    assert main([str(run_dir), "--out", str(out), "--input-size", "96x64"]) == 0, capsys.readouterr().err
    engine = InferenceEngine(model_path=out, threads=1)
    assert engine.contract.input_hw == (64, 96)
    dims = [d.dim_value for d in onnx.load(str(out)).graph.input[0].type.tensor_type.shape.dim]
    assert dims[-2:] == [64, 96]
    default = tmp_path / "default.onnx"
    assert main([str(run_dir), "--out", str(default)]) == 0
    plain = InferenceEngine(model_path=default, threads=1).contract
    assert plain.input_hw != (64, 96)
    assert plain.config_digest != engine.contract.config_digest  # the recorded config changed too
    assert json.loads(engine.contract.extra["nutsedge.trained_input_hw"]) == list(plain.input_hw)
    assert "nutsedge.trained_input_hw" not in plain.extra
    # σ at the input follows the input's width (eq. (3)'s σ is given at the dataset's frame width)
    assert engine.contract.sigma_px == pytest.approx(plain.sigma_px * 96 / plain.input_hw[1])
    for bad, message in (("96", "expected WxH"), ("96x32", "height 32 px must be in [64, 4096]")):
        assert main([str(run_dir), "--out", str(tmp_path / "x.onnx"), "--input-size", bad]) == 1
        assert message in capsys.readouterr().err


def test_the_rpn_proposals_can_be_set_for_inference(
    run_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """--rpn-proposals sets how many region proposals reach the box head in the graph: with 2, no
    more than 2 plants come out of a frame that fills any cap at score floor 0; out of range is refused."""
    from export.scenes import scene_frame

    frame = scene_frame((96, 128), seed=1, n_plants=6).rgb
    found, digest = {}, {}
    for n in (2, 40):
        out = tmp_path / f"p{n}.onnx"
        argv = [str(run_dir), "--out", str(out), "--rpn-proposals", str(n), "--detections-per-img", "20"]
        assert main([*argv, "--box-score-thresh", "0.0"]) == 0, capsys.readouterr().err
        engine = InferenceEngine(model_path=out, threads=1, score_threshold=0.0)
        found[n], digest[n] = len(engine.infer(frame).instances), engine.contract.config_digest
    assert 1 <= found[2] <= 2 < found[40]
    assert digest[2] != digest[40]  # the recorded config follows the flag
    assert main([str(run_dir), "--out", str(tmp_path / "x.onnx"), "--rpn-proposals", "0"]) == 1
    assert "--rpn-proposals: in [1, 1000]" in capsys.readouterr().err


def test_the_peak_threshold_is_refused_for_a_model_without_a_centre_map(
    run_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """--peak-threshold needs a centre map (tests/export/test_centre_map_export.py sets one)."""
    assert main([str(run_dir), "--out", str(tmp_path / "x.onnx"), "--peak-threshold", "0.5"]) == 1
    assert "has no centre map" in capsys.readouterr().err


def test_an_exported_file_exports_again_with_a_higher_score_floor(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The shipped model's way to a faster file: its own weights (read back from the ONNX file with
    the training config, `--config`) exported with the edge's threshold as the graph's score floor
    give the same plants above it."""
    import dataclasses

    import numpy as np
    from helpers.tiny_model import write_onnx

    from train.model.builders import build_model
    from train.training.config import load_config

    torch.set_num_threads(1)
    text = (Path(__file__).resolve().parents[2] / "configs" / "tiny_test.toml").read_text()
    text = text.replace('backbone = "resnet18_fpn"', 'backbone = "mobilenet_v3_large_fpn"')
    trained_toml, frozen_toml = tmp_path / "trained.toml", tmp_path / "frozen.toml"
    trained_toml.write_text(text)
    frozen_toml.write_text(text.replace('norm = "batch"', 'norm = "frozen"'))
    cfg = load_config(trained_toml)
    cfg = dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, box_score_thresh=0.0))
    torch.manual_seed(0)
    model = build_model(cfg.model).eval()
    with torch.no_grad():
        for p in model.parameters():
            p.add_(torch.randn_like(p) * 0.01)
    first = write_onnx(model, cfg, tmp_path / "first.onnx")
    x = np.random.default_rng(3).random((128, 128, 3)) * 255
    frame = x.astype(np.uint8)
    scores = sorted(i.score for i in InferenceEngine(model_path=first, threads=1).infer(frame).instances)
    assert len(scores) >= 4
    floor = scores[len(scores) // 2]
    again = tmp_path / "again.onnx"
    argv = [
        str(first),
        "--out",
        str(again),
        "--box-score-thresh",
        f"{floor:.6f}",
        "--score-threshold",
        f"{floor:.6f}",
    ]
    assert main(argv) == 1  # as any unreadable checkpoint
    assert "--config CONFIG.toml" in capsys.readouterr().err
    assert main([*argv, "--config", str(frozen_toml)]) == 0
    high = InferenceEngine(model_path=again, threads=1)
    assert high.graph_score_floor == pytest.approx(floor, abs=1e-6)
    low = InferenceEngine(model_path=first, threads=1, score_threshold=high.score_threshold)
    a, b = low.infer(frame).instances, high.infer(frame).instances
    assert 0 < len(b) == len(a) < len(scores)
    for p, q in zip(a, b, strict=True):
        assert p.score == pytest.approx(q.score, abs=1e-4)
        np.testing.assert_allclose(p.box_xyxy_px, q.box_xyxy_px, atol=1e-2)
        np.testing.assert_allclose(p.prob_box, q.prob_box, atol=1e-3)
