"""Builders (Algs. a-d), config switches, mixed annotation levels, suppression, initial weights."""

from __future__ import annotations

import dataclasses
import tomllib
from pathlib import Path

import pytest
import torch

from train.model.builders import (
    InputSizeError,
    build_faster_rcnn,
    build_mask_rcnn_ce,
    build_mask_rcnn_kl,
    build_model,
)
from train.model.config import ConfigError, ModelConfig
from train.model.suppression import box_nms_recall_ceiling, mask_nms, mask_nms_recall_ceiling, overlap_share
from train.model.weights import InitWeightsError, load_initial_weights

CONFIGS = Path(__file__).resolve().parents[2] / "configs"
torch.set_num_threads(2)


def tiny_cfg(**overrides: object) -> ModelConfig:
    table = tomllib.loads((CONFIGS / "tiny_test.toml").read_text())["model"]
    return dataclasses.replace(ModelConfig.from_table(table), **overrides)  # type: ignore[arg-type]


def _plant_batch() -> tuple[list[torch.Tensor], list[dict[str, torch.Tensor]]]:
    """Two 128x128 images, bright crosses on dark noise; image 0 mask-level, image 1 box-only."""
    g = torch.Generator().manual_seed(0)
    images, targets = [], []
    for k, (cx, cy) in enumerate(((40, 50), (85, 70))):
        im = torch.rand(3, 128, 128, generator=g) * 0.2
        m = torch.zeros(128, 128, dtype=torch.uint8)
        m[cy - 2 : cy + 2, cx - 25 : cx + 25] = 1
        m[cy - 25 : cy + 25, cx - 2 : cx + 2] = 1
        im[1][m.bool()] = 0.9
        box = torch.tensor([[cx - 25.0, cy - 25.0, cx + 25.0, cy + 25.0]])
        t = {"boxes": box, "labels": torch.tensor([1]), "masks": m[None], "has_mask": torch.tensor(k == 0)}
        images.append(im)
        targets.append(t)
    return images, targets


@pytest.mark.parametrize("builder", [build_mask_rcnn_kl, build_mask_rcnn_ce, build_faster_rcnn])
def test_each_builder_trains_and_loss_falls(builder: object) -> None:
    assert callable(builder)
    torch.manual_seed(0)
    model = builder(tiny_cfg())
    images, targets = _plant_batch()
    targets[1]["has_mask"] = torch.tensor(True)
    opt = torch.optim.AdamW(model.parameters(), lr=1e-3)
    losses = []
    for _ in range(8):
        loss = sum(model(images, targets).values())
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(float(loss.detach()))
    first, last = sum(losses[:2]) / 2, sum(losses[-2:]) / 2
    assert last < 0.8 * first, losses


def test_config_switches_architecture_and_loss() -> None:
    kl = build_model(tiny_cfg(mask_loss="kl"))
    ce = build_model(tiny_cfg(mask_loss="ce"))
    fr = build_model(tiny_cfg(architecture="faster_rcnn"))
    assert kl.roi_heads.mask_loss == "kl" and ce.roi_heads.mask_loss == "ce"
    assert kl.roi_heads.has_mask() and not fr.roi_heads.has_mask()
    images, targets = _plant_batch()
    assert "loss_mask" in kl(images, targets) and "loss_mask" not in fr(images, targets)


def test_mask_resolution_and_head_widths_follow_config() -> None:
    model = build_model(tiny_cfg(mask_resolution=56, mask_head_channels=(16,)))
    model.eval()
    with torch.no_grad():
        feats = model.backbone(torch.zeros(1, 3, 128, 128))
        pooled = model.roi_heads.mask_roi_pool(feats, [torch.tensor([[0.0, 0.0, 50.0, 50.0]])], [(128, 128)])
        logits = model.roi_heads.mask_predictor(model.roi_heads.mask_head(pooled))
    assert logits.shape == (1, 2, 56, 56)


def test_anchor_levels_match_backbone_and_mismatch_is_a_config_error() -> None:
    model = build_model(tiny_cfg(backbone="mobilenet_v3_large_fpn"))
    assert len(model.rpn.anchor_generator.sizes) == 4  # strides 16, 32, 32 + pool
    images, targets = _plant_batch()
    assert float(sum(model(images, targets).values()).detach()) > 0  # the RPN head fits every level
    with pytest.raises(ConfigError, match="same number of sizes"):
        build_model(
            tiny_cfg(anchor_sizes_px=((32, 64), (128,), (256,), (512,)), backbone="mobilenet_v3_large_fpn")
        )
    with pytest.raises(ConfigError, match=r"model\.anchor_sizes_px: resnet18_fpn gives 5 feature levels"):
        build_model(tiny_cfg(anchor_sizes_px=((32,), (64,), (128,))))


def test_box_only_images_contribute_no_mask_loss_through_gradients() -> None:
    torch.manual_seed(0)
    model = build_mask_rcnn_kl(tiny_cfg())
    images, targets = _plant_batch()
    only_box = [images[1]], [targets[1]]
    loss = model(*only_box)["loss_mask"]
    assert float(loss.detach()) == 0.0
    loss.backward()
    grads = [p.grad for n, p in model.named_parameters() if n.startswith("roi_heads.mask_")]
    assert all(g is not None and float(g.abs().sum()) == 0.0 for g in grads)

    def mask_grad(tg: list[dict[str, torch.Tensor]]) -> torch.Tensor:
        model.zero_grad()
        torch.manual_seed(5)
        model(images, tg)["loss_mask"].backward()
        w = model.roi_heads.mask_predictor.mask_fcn_logits.weight.grad
        assert w is not None
        return w.clone()

    base = mask_grad(targets)
    assert float(base.abs().sum()) > 0  # the mask-level image does give a mask gradient
    # Changing the box-only image's (ignored) mask changes nothing; flagging it as masked does.
    changed = [targets[0], {**targets[1], "masks": torch.ones_like(targets[1]["masks"])}]
    assert torch.equal(mask_grad(changed), base)
    flagged = [targets[0], {**changed[1], "has_mask": torch.tensor(True)}]
    assert not torch.equal(mask_grad(flagged), base)


def test_skeleton_target_needs_kl_loss() -> None:
    model = build_mask_rcnn_ce(tiny_cfg())
    images, targets = _plant_batch()
    t0 = {k: v for k, v in targets[0].items() if k != "masks"}
    t0["nspm"] = targets[0]["masks"].float() * 0.8
    with pytest.raises(ValueError, match="mask_loss 'ce'"):
        model(images, [t0, targets[1]])


def test_wrong_input_size_is_rejected_with_the_configured_size() -> None:
    model = build_model(tiny_cfg())
    model.eval()
    with pytest.raises(InputSizeError, match="configured for 128x128"):
        model([torch.zeros(3, 100, 128)])


def test_eval_outputs_and_detection_limit() -> None:
    model = build_model(tiny_cfg(box_score_thresh=0.0, detections_per_img=7, mask_nms_thresh=0.5))
    model.eval()
    with torch.no_grad():
        out = model([torch.rand(3, 128, 128)])[0]
    assert out["boxes"].shape[0] <= 7 and out["masks"].shape[1:] == (1, 128, 128)


def test_mask_nms_keeps_overlapping_plants_and_removes_duplicates() -> None:
    # Two plants with the same box but disjoint masks (a "+" and an "x"), and a duplicate of the first.
    m = 28
    plus = torch.zeros(m, m)
    plus[12:16, :] = 1
    plus[:, 12:16] = 1
    ex = torch.zeros(m, m)
    for i in range(m):
        ex[i, max(i - 1, 0) : i + 2] = 1
        ex[i, max(m - i - 2, 0) : m - i + 1] = 1
    ex = ex * (1 - plus)
    boxes = torch.tensor([[10.0, 10.0, 110.0, 110.0], [10.0, 10.0, 110.0, 110.0], [12.0, 12.0, 112.0, 112.0]])
    probs = torch.stack([plus, ex, plus])[:, None]
    keep = mask_nms(boxes, torch.tensor([0.9, 0.8, 0.7]), probs, (128, 128), 0.5)
    assert keep.tolist() == [0, 1]
    assert mask_nms(boxes[:0], torch.zeros(0), probs[:0], (128, 128), 0.5).numel() == 0


def test_recall_ceilings_on_overlapping_true_boxes() -> None:
    boxes = [torch.tensor([[0.0, 0.0, 100.0, 100.0], [5.0, 5.0, 100.0, 100.0], [200.0, 200.0, 220.0, 220.0]])]
    masks = torch.zeros(3, 230, 230, dtype=torch.bool)
    masks[0, 0:100, 0:20] = True
    masks[1, 5:100, 50:70] = True
    masks[2, 200:220, 200:220] = True
    assert overlap_share(boxes, 0.5) == pytest.approx(2 / 3)
    assert box_nms_recall_ceiling(boxes, 0.5) == pytest.approx(2 / 3)
    assert box_nms_recall_ceiling(boxes, 0.95) == 1.0
    assert mask_nms_recall_ceiling([masks], 0.5) == 1.0
    assert box_nms_recall_ceiling([], 0.5) == 1.0


def test_initial_weights_from_a_saved_checkpoint(tmp_path: Path) -> None:
    torch.manual_seed(1)
    src = build_model(tiny_cfg())
    path = tmp_path / "init.pt"
    torch.save({"model": src.state_dict()}, path)
    torch.manual_seed(2)
    dst = build_model(tiny_cfg())
    report = load_initial_weights(dst, path)
    assert len(report.loaded) > 50
    for k, v in src.state_dict().items():
        assert torch.equal(v, dst.state_dict()[k]), k

    # A COCO-like checkpoint: 91 classes; the class-specific predictors are skipped, the rest load.
    coco = build_model(tiny_cfg(num_classes=91))
    torch.save(coco.state_dict(), tmp_path / "coco.pt")
    report = load_initial_weights(build_model(tiny_cfg()), tmp_path / "coco.pt")
    assert any(k.startswith("roi_heads.box_predictor.cls_score") for k in report.skipped_class_specific)


def test_initial_weights_that_do_not_fit_raise_clear_errors(tmp_path: Path) -> None:
    path = tmp_path / "other.pt"
    torch.save(build_model(tiny_cfg(fpn_channels=32)).state_dict(), path)
    with pytest.raises(InitWeightsError, match="shape mismatch"):
        load_initial_weights(build_model(tiny_cfg()), path)
    torch.save(build_faster_rcnn(tiny_cfg()).state_dict(), path)
    with pytest.raises(InitWeightsError, match=r"absent from the file: roi_heads\.mask_head"):
        load_initial_weights(build_model(tiny_cfg()), path)
    load_initial_weights(build_model(tiny_cfg()), path, ignore_prefixes=("roi_heads.mask_",))
    with pytest.raises(InitWeightsError, match="no such weights file"):
        load_initial_weights(build_model(tiny_cfg()), tmp_path / "missing.pt")
    (tmp_path / "junk.pt").write_text("not a checkpoint")
    with pytest.raises(InitWeightsError, match="not a torch checkpoint"):
        load_initial_weights(build_model(tiny_cfg()), tmp_path / "junk.pt")
