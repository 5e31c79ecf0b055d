"""Review file of III-C.2: written, classified by a person, read back."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from helpers.synthetic_plants import plant_map, random_plant

from train.metrics import HumanPlant, ModelPlant, aggregate, evaluate_image
from train.review import ReviewError, read_review, review_inputs, write_review


def _evaluated(tmp_path: Path) -> tuple[Path, list]:
    rng = np.random.default_rng(2)
    plants = [random_plant(rng, centre_px=(150.0 + 300 * k, 200.0), frame_hw=(400, 800)) for k in range(2)]
    human = [
        HumanPlant(box_xyxy_px=tuple(map(float, p.box_xyxy_px)), skeleton_px=p.segments_px) for p in plants
    ]
    model = [
        ModelPlant(
            box_xyxy_px=tuple(map(float, plants[0].box_xyxy_px)),
            score=0.9,
            prob=plant_map(plants[0]),
            prob_offset_uv_px=plants[0].box_xyxy_px[:2],
        ),
        ModelPlant(
            box_xyxy_px=(700.0, 300.0, 760.0, 360.0),
            score=0.4,
            prob=np.full((60, 60), 0.8, np.float32),
            prob_offset_uv_px=(700, 300),
        ),
    ]
    image_path = tmp_path / "img.png"
    cv2.imwrite(str(image_path), np.full((400, 800, 3), 90, np.uint8))
    ev = evaluate_image(image_id=5, shape_hw=(400, 800), human=human, model=model)
    return write_review(
        tmp_path / "review", review_inputs(ev, image_path=image_path, human=human, model=model)
    ), [ev]


def test_review_round_trip(tmp_path: Path) -> None:
    path, evs = _evaluated(tmp_path)
    doc = json.loads(path.read_text())
    assert len(doc["cases"]) == 2 and all(c["class"] == "" for c in doc["cases"])
    for c in doc["cases"]:
        crop = cv2.imread(str(path.parent / c["crop"]))
        assert crop is not None and crop.shape[0] > 20
        assert (crop == (0, 0, 255)).all(axis=2).any() or c["sides"] == ["human"]  # the model drawn in red
    with pytest.raises(ReviewError, match="not classified"):
        read_review(path.parent)
    assert len(read_review(path.parent, require_classified=False)) == 2
    for c in doc["cases"]:
        c["class"] = "B_o_FN" if c["sides"] == ["human"] else "B_o_FP"
    path.write_text(json.dumps(doc))
    cases = read_review(path.parent)
    assert sorted(c.label_class for c in cases) == ["B_o_FN", "B_o_FP"] and not any(c.auto for c in cases)
    table = aggregate(evs, reviewed=cases)
    assert (table["R_a"], table["B_o_FN"], table["B_o_FP"], table["unclassified"]) == (1, 1, 1, 0)
    assert table["r_a"] == pytest.approx(0.5) and table["r_fp"] == pytest.approx(1 / 3)


def test_review_errors(tmp_path: Path) -> None:
    with pytest.raises(ReviewError, match="no review file"):
        read_review(tmp_path)
    path, _ = _evaluated(tmp_path)
    doc = json.loads(path.read_text())
    doc["cases"][0]["class"] = "B_x_FP"
    path.write_text(json.dumps(doc))
    with pytest.raises(ReviewError, match="unknown class 'B_x_FP'"):
        read_review(path.parent, require_classified=False)
    doc["cases"][0]["class"] = "B_o_FP"
    path.write_text(json.dumps(doc))
    (path.parent / doc["cases"][1]["crop"]).unlink()
    with pytest.raises(ReviewError, match=r"crop .* is missing"):
        read_review(path.parent, require_classified=False)
    path.write_text("{not json")
    with pytest.raises(ReviewError, match="not JSON"):
        read_review(path.parent)
