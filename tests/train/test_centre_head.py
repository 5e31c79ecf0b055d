"""The plant-centre head (train/model/centre_head.py): its soft target, loss and read-out, the
model that carries it in training and inference, and the ONNX file the edge reads it from."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch
from helpers.tiny_model import tiny_config

from train.model.builders import build_model, parameter_groups
from train.model.centre_head import (
    CentrePredictor,
    bilinear_cell_target,
    centre_cells_on_boxes,
    centre_loss,
    centres_from_logits,
)
from train.model.config import ConfigError, ModelConfig


def test_bilinear_target_sums_to_one_and_its_mean_is_the_point() -> None:
    m = 28
    cells = torch.tensor([[3.3, 20.7], [14.0, 14.0], [0.9, 26.2], [0.1, 27.9]])
    t = bilinear_cell_target(cells, m)
    assert torch.allclose(t.sum(dim=(1, 2)), torch.ones(4))
    grid = torch.arange(m) + 0.5
    u = (t.sum(dim=1) * grid).sum(dim=1)
    v = (t.sum(dim=2) * grid).sum(dim=1)
    # Inside the border half-cells the mean is exact; in them the border cell takes all.
    assert torch.allclose(u[:3], cells[:3, 0], atol=1e-5) and torch.allclose(v[:3], cells[:3, 1], atol=1e-5)
    assert float(u[3]) == 0.5 and float(v[3]) == 27.5
    assert int((t[0] > 0).sum()) == 4


def test_cells_on_boxes_and_the_read_out_invert_each_other() -> None:
    boxes = torch.tensor([[10.0, 20.0, 110.0, 70.0], [0.0, 0.0, 28.0, 56.0]])
    centres = torch.tensor([[40.0, 50.0], [7.0, 49.0]])
    cells = centre_cells_on_boxes(centres, boxes, torch.tensor([0, 1]), 28)
    assert torch.allclose(cells, torch.tensor([[8.4, 16.8], [7.0, 24.5]]), atol=1e-5)
    # logits = log of the soft target: the softmax is the target, its mean the centre again.
    logits = torch.log(bilinear_cell_target(cells, 28) + 1e-12)
    assert torch.allclose(centres_from_logits(logits, boxes), centres, atol=1e-3)
    outside = centre_cells_on_boxes(
        torch.tensor([[5.0, 50.0], [float("nan"), 1.0]]), boxes, torch.tensor([0, 1]), 28
    )
    assert bool(torch.isnan(outside).all())


def test_loss_is_least_at_the_target_and_skips_unknown_centres() -> None:
    boxes = [torch.tensor([[0.0, 0.0, 56.0, 56.0], [10.0, 10.0, 66.0, 66.0]])]
    gt = [torch.tensor([[20.0, 30.0], [float("nan"), float("nan")]])]
    idx = [torch.tensor([0, 1])]
    target = bilinear_cell_target(torch.tensor([[10.0, 15.0]]), 28)
    good = torch.zeros(2, 28, 28)
    good[0] = torch.log(target[0] + 1e-9)
    shifted = torch.zeros(2, 28, 28)
    shifted[0] = torch.roll(good[0], shifts=3, dims=1)
    flat = torch.zeros(2, 28, 28)
    lg, ls, lf = (centre_loss(x, boxes, gt, idx) for x in (good, shifted, flat))
    assert float(lg) < float(ls) and float(lg) < float(lf)
    assert math.isclose(float(lf), math.log(28 * 28), rel_tol=1e-5)  # only the one known centre counts
    # The second RoI's logits do not matter: its centre is unknown.
    other = good.clone()
    other[1] = torch.randn(28, 28) * 5
    assert torch.allclose(centre_loss(other, boxes, gt, idx), lg)
    none = torch.zeros(1, 28, 28, requires_grad=True)
    zero = centre_loss(none, [boxes[0][1:]], [gt[0][1:]], [torch.tensor([0])])
    zero.backward()
    assert float(zero.detach()) == 0.0 and none.grad is not None


def test_the_predictor_learns_a_centre_to_under_a_cell() -> None:
    torch.manual_seed(0)
    head = CentrePredictor(8, 8)
    boxes = torch.tensor([[0.0, 0.0, 100.0, 100.0]]).repeat(6, 1)
    true = torch.tensor([[20.0, 30.0], [50.0, 50.0], [70.0, 25.0], [35.0, 80.0], [60.0, 60.0], [15.0, 15.0]])
    # Local evidence, as the mask head's features carry it: a bump where the leaves meet.
    yy, xx = torch.meshgrid(torch.arange(14) + 0.5, torch.arange(14) + 0.5, indexing="ij")
    c = true / 100 * 14
    bump = torch.exp(-((xx - c[:, 0, None, None]) ** 2 + (yy - c[:, 1, None, None]) ** 2) / 2)
    feats = 0.3 * torch.randn(6, 8, 14, 14)
    feats[:, 0] += 3 * bump
    opt = torch.optim.Adam(head.parameters(), lr=1e-2)
    for _ in range(200):
        opt.zero_grad()
        loss = centre_loss(head(feats), [boxes], [true], [torch.arange(6)])
        loss.backward()
        opt.step()
    err = (centres_from_logits(head(feats), boxes) - true).norm(dim=1).detach()
    assert float(err.max()) < 100 / 28, err


def test_config_checks_the_centre_head() -> None:
    with pytest.raises(ConfigError, match="centre_head"):
        ModelConfig(architecture="faster_rcnn", centre_head=True)
    with pytest.raises(ConfigError, match="centre_loss_weight"):
        ModelConfig(centre_head=True, centre_loss_weight=0.0)
    cfg = ModelConfig.from_table({"centre_head": True, "centre_loss_weight": 0.5})
    assert cfg.centre_head and cfg.centre_loss_weight == 0.5


def _tiny_centre_model() -> torch.nn.Module:
    torch.manual_seed(0)
    return build_model(tiny_config(centre_head=True, detections_per_img=10).model)


def test_the_model_trains_the_head_and_gives_centres_in_their_boxes() -> None:
    torch.set_num_threads(1)
    model = _tiny_centre_model()
    assert any(
        p is q
        for p in parameter_groups(model)["mask_head"]
        for q in model.roi_heads.centre_predictor.parameters()
    )
    model.train()
    img = torch.rand(3, 128, 128)
    boxes = torch.tensor([[20.0, 20.0, 80.0, 90.0], [60.0, 10.0, 120.0, 60.0]])
    nspm = torch.zeros(2, 128, 128)
    nspm[0, 40:60, 30:70] = 1.0
    nspm[1, 20:40, 70:110] = 1.0
    target = {
        "boxes": boxes,
        "labels": torch.ones(2, dtype=torch.int64),
        "has_mask": torch.tensor(True),
        "nspm": nspm,
        "centres": torch.tensor([[50.0, 55.0], [90.0, 35.0]]),
    }
    losses = model([img], [target])
    assert "loss_centre" in losses and math.isfinite(float(losses["loss_centre"].detach()))
    losses["loss_centre"].backward()
    head = model.roi_heads.centre_predictor
    assert all(p.grad is not None for p in head.parameters())
    # The logits start at zero (a uniform softmax), so the first gradient reaches their layer.
    assert float(head.logits.weight.grad.abs().sum()) > 0 and float(losses["loss_centre"].detach()) > 0
    # A target without centres (e.g. real photos) gives the head nothing to learn.
    del target["centres"]
    assert float(model([img], [target])["loss_centre"].detach()) == 0.0
    model.eval()
    with torch.no_grad():
        d = model([img])[0]
    assert d["centres"].shape == (len(d["boxes"]), 2) and len(d["boxes"]) > 0
    b, c = d["boxes"], d["centres"]
    assert bool(((c >= b[:, :2] - 1e-3) & (c <= b[:, 2:] + 1e-3)).all())


def test_the_export_carries_centres_to_the_edge(tmp_path: Path) -> None:
    from edge.inference import InferenceEngine
    from edge.skeleton.decode import decode_instance
    from export.pipeline import export_model

    torch.set_num_threads(1)
    cfg = tiny_config(centre_head=True, detections_per_img=10)
    model = _tiny_centre_model().eval()
    out = tmp_path / "centre.onnx"
    res = export_model(model=model, config=cfg, config_dict=cfg.to_dict(), out=out, code_version="test")
    assert res.parity.ok, res.parity.summary()
    assert (
        all(f.max_centre_diff_px is not None for f in res.parity.frames)
        and "|Δcentre|" in res.parity.summary()
    )
    engine = InferenceEngine(model_path=out, threads=1, score_threshold=0.0)
    assert "centres" in engine.output_names
    frame = (np.random.default_rng(0).random((200, 300, 3)) * 255).astype(np.uint8)
    found = engine.infer(frame).instances
    assert found, "a random model with score threshold 0 detects something"
    for inst in found:
        assert inst.centre_px is not None
        # In frame px: the 300 x 200 frame fills the 128 x 128 input's top 85 rows (letterbox), so
        # the input spans 300 x 300 frame px; a random model's boxes may reach into the padding.
        assert 0 <= inst.centre_px[0] <= 300 and 0 <= inst.centre_px[1] <= 300
        dec = decode_instance(inst.prob_box, offset_uv_px=inst.offset_uv_px, centre_px=inst.centre_px)
        if dec.centre_px is not None:
            assert dec.centre_method == "head" and dec.centre_px == pytest.approx(inst.centre_px)


def test_the_edge_refuses_centres_of_the_wrong_shape() -> None:
    from edge.inference import ModelOutputError, check_centres

    good = {"centres": np.array([[10.0, 20.0]], np.float32)}
    assert check_centres({}, n=1, scale=0.5) is None
    got = check_centres(good, n=1, scale=0.5)
    assert got is not None and got.tolist() == [[20.0, 40.0]]
    with pytest.raises(ModelOutputError, match="centres must be"):
        check_centres(good, n=2, scale=1.0)
    with pytest.raises(ModelOutputError, match="NaN"):
        check_centres({"centres": np.array([[np.nan, 1.0]], np.float32)}, n=1, scale=1.0)


def test_initial_weights_without_the_head_load_with_its_prefix_ignored(tmp_path: Path) -> None:
    from train.model.weights import InitWeightsError, load_initial_weights

    plain = build_model(tiny_config(detections_per_img=10).model)
    path = tmp_path / "plain.pt"
    torch.save(plain.state_dict(), path)
    model = _tiny_centre_model()
    with pytest.raises(InitWeightsError, match="centre_predictor"):
        load_initial_weights(model, path)
    report = load_initial_weights(model, path, ignore_prefixes=["roi_heads.centre_predictor"])
    assert report.missing_allowed and all("centre_predictor" in k for k in report.missing_allowed)


def test_centre_targets_stay_float32_on_bf16_boxes() -> None:
    """Under bf16 autocast the proposals are bf16; the centre must not be rounded to them."""
    boxes = torch.tensor([[500.0, 100.0, 560.0, 160.0]], dtype=torch.bfloat16)
    cells = centre_cells_on_boxes(torch.tensor([[531.3, 130.6]]), boxes, torch.tensor([0]), 28)
    assert cells.dtype == torch.float32
    assert torch.allclose(
        cells, torch.tensor([[(531.3 - 500.0) / 60 * 28, (130.6 - 100.0) / 60 * 28]]), atol=1e-4
    )
