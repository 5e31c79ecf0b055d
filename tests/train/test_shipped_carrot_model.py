"""The shipped real-photo model (edge/models/carrot_weed.onnx): its contract and a held-out photo."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from edge.inference import InferenceEngine
from edge.model_contract import parse_metadata

REPO = Path(__file__).resolve().parents[2]
MODEL = REPO / "edge" / "models" / "carrot_weed.onnx"
PHOTOS = REPO.parent / "shared" / "data" / "carrot-weed"
HELD_OUT = "IMG_3438"  # in the test part of `nutsedge data split ... --test 12 [--val 6] --seed 0`


def test_the_contract_carries_its_backbone_threshold_and_test_figures() -> None:
    import onnx

    props = {p.key: p.value for p in onnx.load(str(MODEL), load_external_data=False).metadata_props}
    assert props["nutsedge.backbone"] == "efficientnet_lite0_fpn_s16"
    assert json.loads(props["nutsedge.input_hw"]) == [384, 512]
    contract = parse_metadata(props)
    assert contract.score_threshold == pytest.approx(0.9)  # the best F1 on the validation photos
    ev = json.loads(props["nutsedge.evaluation"])
    assert {"precision", "recall", "mask_iou", "test_set"} <= set(ev)
    assert "validation" in ev["threshold_chosen_on"]


def test_it_finds_the_weeds_of_a_held_out_photo_and_nothing_on_bare_soil() -> None:
    if not PHOTOS.is_dir():
        pytest.skip(f"{PHOTOS} is absent (../shared holds the carrot-weed photos)")
    import cv2
    import numpy as np

    from train.photoset import components

    rgb = cv2.cvtColor(cv2.imread(str(PHOTOS / "images" / f"{HELD_OUT}.jpg")), cv2.COLOR_BGR2RGB)
    mask = cv2.imread(str(PHOTOS / "masks" / f"{HELD_OUT}.png"), cv2.IMREAD_UNCHANGED)
    weeds = components(mask == 2, min_area_px=400, merge_px=5)
    engine = InferenceEngine(model_path=MODEL, threads=1)
    found = engine.infer(rgb).instances
    assert found, "no detection on a photo with weeds"
    centres = [((b[0] + b[2]) / 2, (b[1] + b[3]) / 2) for b in (i.box_xyxy_px for i in found)]
    on_weed = sum(any(w[int(v), int(u)] for w in weeds) or _near(weeds, u, v) for u, v in centres)
    assert on_weed >= 1
    soil = np.full_like(rgb, (120, 90, 70))
    assert not engine.infer(soil).instances


def _near(weeds: list, u: float, v: float, r: int = 40) -> bool:
    return any(w[max(int(v) - r, 0) : int(v) + r, max(int(u) - r, 0) : int(u) + r].any() for w in weeds)
