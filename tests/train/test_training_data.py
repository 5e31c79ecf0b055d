"""Targets from the dataset contract: boxes, masks, P_S, letterbox, flips."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from train.coco import DatasetError, load_coco
from train.training.data import DetectionDataset, SampleSpec, letterbox, make_sample
from train.training.toy_dataset import write_toy_coco


@pytest.mark.parametrize("level", ["box", "mask", "skeleton"])
def test_targets_per_annotation_level(tmp_path: Path, level: str) -> None:
    path = write_toy_coco(tmp_path, n_images=2, width_px=192, height_px=128, level=level, seed=3)
    recs = load_coco(path)
    image, t = make_sample(recs[0], SampleSpec(width_px=96, height_px=64))
    n = len(recs[0].instances)
    assert image.shape == (3, 64, 96) and float(image.min()) >= 0 and float(image.max()) <= 1
    assert t["boxes"].shape == (n, 4) and t["labels"].tolist() == [1] * n
    assert bool(t["has_mask"]) == (level != "box")
    assert ("masks" in t) == (level == "mask") and ("nspm" in t) == (level == "skeleton")
    # boxes scaled by 0.5 exactly
    want = torch.tensor([inst.box_xyxy_px for inst in recs[0].instances]) * 0.5
    assert torch.allclose(t["boxes"], want.float())
    if level == "mask":
        assert t["masks"].dtype == torch.uint8 and t["masks"].shape == (n, 64, 96)
    if level == "skeleton":
        ps = t["nspm"]
        assert ps.shape == (n, 64, 96) and float(ps.min()) >= 0 and float(ps.max()) <= 1
        x0, y0, x1, y1 = t["boxes"][0].tolist()
        outside = ps[0].clone()
        outside[int(np.floor(y0)) : int(np.ceil(y1)), int(np.floor(x0)) : int(np.ceil(x1))] = 0
        assert float(outside.abs().sum()) == 0.0  # 0 outside the instance box (eq. (3))
        assert float(ps[0].max()) > 0.9  # 1 on the midrib


def test_letterbox_keeps_aspect_top_left() -> None:
    img = np.full((100, 100, 3), 200, np.uint8)
    out, s = letterbox(img, 80, 40)
    assert s == pytest.approx(0.4) and out.shape == (40, 80, 3)
    assert out[:, :40].min() == 200 and out[:, 40:].max() == 0


def test_flips_are_reproducible_and_move_boxes(tmp_path: Path) -> None:
    path = write_toy_coco(tmp_path, n_images=6, width_px=64, height_px=64, level="mask", seed=4)
    ds = DetectionDataset(
        records=load_coco(path), spec=SampleSpec(width_px=64, height_px=64, flip=True, seed=1)
    )
    a = [ds[(0, i)][1]["boxes"] for i in range(6)]
    b = [ds[(0, i)][1]["boxes"] for i in range(6)]
    assert all(torch.equal(x, y) for x, y in zip(a, b, strict=True))
    plain = [make_sample(r, ds.spec)[1]["boxes"] for r in ds.records]
    assert any(not torch.equal(x, y) for x, y in zip(a, plain, strict=True))
    # a flipped mask still lies inside its flipped box
    for i in range(6):
        _, t = ds[(0, i)]
        ys, xs = np.nonzero(t["masks"][0].numpy())
        x0, y0, x1, y1 = t["boxes"][0].tolist()
        assert xs.min() >= x0 - 1 and xs.max() <= x1 and ys.min() >= y0 - 1 and ys.max() <= y1


def test_mask_level_without_rle_is_a_dataset_error(tmp_path: Path) -> None:
    path = write_toy_coco(tmp_path, n_images=1, width_px=64, height_px=64, level="box")
    path.write_text(path.read_text().replace('"annotation_level": "box"', '"annotation_level": "mask"'))
    with pytest.raises(DatasetError, match="has no RLE segmentation"):
        make_sample(load_coco(path)[0], SampleSpec(width_px=64, height_px=64))


def test_centres_follow_the_letterbox_and_the_flips(tmp_path: Path) -> None:
    path = write_toy_coco(tmp_path, n_images=1, width_px=192, height_px=128, level="skeleton", seed=5)
    rec = load_coco(path)[0]
    spec = SampleSpec(width_px=96, height_px=64)
    want = torch.tensor([inst.center_px for inst in rec.instances]) * 0.5
    _, t = make_sample(rec, spec)
    assert torch.allclose(t["centres"], want.float())
    _, th = make_sample(rec, spec, flip_h=True, flip_v=True)
    assert torch.allclose(th["centres"], torch.tensor([96.0, 64.0]) - want.float(), atol=1e-4)
    # each flipped centre stays where its flipped plant is: inside its flipped box
    b, c = th["boxes"], th["centres"]
    assert bool(((c >= b[:, :2] - 1) & (c <= b[:, 2:] + 1)).all())
