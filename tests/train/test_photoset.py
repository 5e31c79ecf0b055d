"""Real photos as datasets: importers (class masks, labelme), COCO segmentations, the split, the CLI."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from train.cli_data import main as data_main
from train.coco import (
    DatasetError,
    load_coco,
    rle_counts_from_string,
    rle_counts_to_string,
    rle_encode,
    segmentation_decode,
)
from train.photoset import components, stratified_split

SHARED = Path(__file__).resolve().parents[3] / "shared" / "data" / "carrot-weed"


def _photo_and_mask(folder: Path, stem: str, plants: list[tuple[int, int, int]], gain: float) -> None:
    """A brown 160x120 photo with green discs (class 2) and one small disc of class 1 (a crop)."""
    (folder / "images").mkdir(parents=True, exist_ok=True)
    (folder / "masks").mkdir(parents=True, exist_ok=True)
    img = np.full((120, 160, 3), (40, 70, 110), np.uint8)
    mask = np.zeros((120, 160), np.uint8)
    for u, v, r in plants:
        cv2.circle(img, (u, v), r, (40, 160, 60), -1)
        cv2.circle(mask, (u, v), r, 2, -1)
    cv2.circle(img, (150, 110), 6, (30, 140, 50), -1)
    cv2.circle(mask, (150, 110), 6, 1, -1)
    cv2.imwrite(str(folder / "images" / f"{stem}.jpg"), np.clip(img * gain, 0, 255).astype(np.uint8))
    cv2.imwrite(str(folder / "masks" / f"{stem}.png"), mask)


@pytest.fixture
def mask_folder(tmp_path: Path) -> Path:
    root = tmp_path / "photos"
    for k in range(6):
        # a plant cut by the image border, two touching leaves split by a 2 px gap, a speck
        _photo_and_mask(
            root, f"p{k}", [(5, 60, 14), (60, 40, 12), (86, 40, 12), (120, 90, 3)], 0.6 + 0.15 * k
        )
    return root


def test_class_masks_become_a_mask_level_dataset_with_derived_skeletons(
    mask_folder: Path, tmp_path: Path
) -> None:
    out = tmp_path / "ds" / "all.json"
    rc = data_main(
        [
            "import-masks",
            "--images",
            str(mask_folder / "images"),
            "--masks",
            str(mask_folder / "masks"),
            "--class",
            "2",
            "--label",
            "weed",
            "--min-area-px",
            "50",
            "--merge-px",
            "2",
            "--out",
            str(out),
        ]
    )
    assert rc == 0
    recs = load_coco(out)
    assert len(recs) == 6
    for rec in recs:
        assert rec.annotation_level == "mask" and rec.path.exists()
        # the border plant and the joined pair; the speck (28 px) is under the area floor; the crop is class 1
        assert len(rec.instances) == 2
        widths = sorted(inst.box_xywh_px[2] for inst in rec.instances)
        assert widths[0] < 25 and widths[1] > 45  # border plant cut at u = 0; the pair merged into one plant
        for inst in rec.instances:
            assert inst.mask is not None and inst.mask.shape == (120, 160)
            assert inst.extra["skeleton_source"] == "derived" and inst.extra["center_source"] == "derived"
            assert len(inst.skeleton_px) >= 1 and inst.center_px is not None
    doc = json.loads(out.read_text())
    assert doc["categories"] == [{"id": 1, "name": "weed", "supercategory": "weed"}]
    assert all(img["labels"] == "derived-skeletons" and img["lighting"] > 0 for img in doc["images"])


def test_the_split_is_by_photo_seeded_and_covers_every_lighting(mask_folder: Path, tmp_path: Path) -> None:
    ds = tmp_path / "ds"
    all_json = ds / "all.json"
    assert (
        data_main(
            [
                "import-masks",
                "--images",
                str(mask_folder / "images"),
                "--masks",
                str(mask_folder / "masks"),
                "--class",
                "2",
                "--min-area-px",
                "50",
                "--out",
                str(all_json),
            ]
        )
        == 0
    )
    assert data_main(["split", str(all_json), "--test", "2", "--seed", "3", "--out", str(ds / "s")]) == 0
    split = json.loads((ds / "s" / "split.json").read_text())
    assert len(split["test"]) == 2 and len(split["train"]) == 4
    assert not set(split["test"]) & set(split["train"])
    lighting = {
        Path(img["file_name"]).name: img["lighting"] for img in json.loads(all_json.read_text())["images"]
    }
    ranked = sorted(lighting, key=lighting.__getitem__)
    # one test photo from the darker half, one from the brighter half
    assert sum(ranked.index(n) < 3 for n in split["test"]) == 1
    test = load_coco(ds / "s" / "test.json")
    assert sorted(r.path.name for r in test) == split["test"] and all(r.path.exists() for r in test)
    again = ds / "s2"
    assert data_main(["split", str(all_json), "--test", "2", "--seed", "3", "--out", str(again)]) == 0
    assert json.loads((again / "split.json").read_text())["test"] == split["test"]
    # the box-level D_r of the library part only
    dr = ds / "dr.json"
    assert (
        data_main(
            [
                "import-masks",
                "--images",
                str(mask_folder / "images"),
                "--masks",
                str(mask_folder / "masks"),
                "--class",
                "2",
                "--min-area-px",
                "50",
                "--level",
                "box",
                "--split",
                str(ds / "s" / "split.json"),
                "--part",
                "train",
                "--out",
                str(dr),
            ]
        )
        == 0
    )
    recs = load_coco(dr)
    assert sorted(r.path.name for r in recs) == split["train"]
    assert all(r.annotation_level == "box" and inst.mask is None for r in recs for inst in r.instances)


def test_a_validation_part_leaves_the_test_part_as_it_was(
    mask_folder: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """--val holds out photos for choosing a threshold: disjoint from train and test, written as
    val.json, and the test part is the one the same seed gives without --val."""
    all_json = tmp_path / "all.json"
    argv = ["import-masks", "--images", str(mask_folder / "images"), "--masks", str(mask_folder / "masks")]
    assert data_main([*argv, "--class", "2", "--min-area-px", "50", "--out", str(all_json)]) == 0
    assert (
        data_main(["split", str(all_json), "--test", "2", "--seed", "3", "--out", str(tmp_path / "a")]) == 0
    )
    assert (
        data_main(
            ["split", str(all_json), "--test", "2", "--val", "2", "--seed", "3", "--out", str(tmp_path / "b")]
        )
        == 0
    )
    plain = json.loads((tmp_path / "a" / "split.json").read_text())
    split = json.loads((tmp_path / "b" / "split.json").read_text())
    assert split["test"] == plain["test"]
    assert len(split["val"]) == 2 and len(split["train"]) == 2
    assert sorted(split["train"] + split["val"]) == plain["train"]
    val = load_coco(tmp_path / "b" / "val.json")
    assert sorted(r.path.name for r in val) == split["val"] and all(r.path.exists() for r in val)
    assert "val" not in plain and not (tmp_path / "a" / "val.json").exists()
    capsys.readouterr()
    rc = data_main(
        ["split", str(all_json), "--test", "2", "--val", "4", "--seed", "3", "--out", str(tmp_path / "c")]
    )
    assert rc != 0 and "--val must be between 0 and 3 photos" in capsys.readouterr().err
    assert not (tmp_path / "c" / "split.json").exists()


def test_stratified_split_refuses_impossible_sizes() -> None:
    with pytest.raises(DatasetError, match="between 1 and 2"):
        stratified_split(["a", "b", "c"], [1.0, 2.0, 3.0], n_test=3, seed=0)
    train, test = stratified_split(["a", "b", "c", "d"], [4.0, 3.0, 2.0, 1.0], n_test=2, seed=0)
    assert len(test) == 2 and sorted(train + test) == ["a", "b", "c", "d"]


def _labelme(folder: Path, shapes: list[dict[str, object]]) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(folder / "f.jpg"), np.full((80, 100, 3), 90, np.uint8))
    path = folder / "f.json"
    path.write_text(
        json.dumps({"imagePath": "f.jpg", "imageWidth": 100, "imageHeight": 80, "shapes": shapes})
    )
    return path


def test_labelme_import_honours_labels_and_lists_what_it_skipped(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    weed = {"label": "weed", "shape_type": "polygon", "points": [[10, 10], [40, 12], [30, 40]]}
    crop = {"label": "crop", "shape_type": "polygon", "points": [[60, 10], [90, 12], [80, 40]]}
    box = {"label": "weed", "shape_type": "rectangle", "points": [[50, 50], [70, 75]]}
    src = _labelme(tmp_path / "lm", [weed, crop, crop, box])
    out = tmp_path / "ds.json"
    assert data_main(["import-labelme", str(src.parent), "--label", "weed", "--out", str(out)]) == 0
    assert "'crop' ×2" in capsys.readouterr().err
    (rec,) = load_coco(out)
    assert len(rec.instances) == 2
    assert rec.annotation_level == "box"  # a rectangle has no mask: the image is box level
    assert data_main(["import-labelme", str(src.parent), "--label", "nutsedge", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "no shape is labelled 'nutsedge'" in err and "'weed' ×2" in err


@pytest.mark.parametrize(
    ("shapes", "message"),
    [
        (
            [{"label": "weed", "shape_type": "polygon", "points": [[1, 1], [5, 5]]}],
            "shapes[0]: a polygon needs at least 3",
        ),
        ([{"label": "weed", "points": "nope"}], "shapes[0]: 'points' must be a list"),
        ([{"label": "weed", "points": [[500, 500], [600, 500], [550, 600]]}], "outside the 100x80 photo"),
    ],
)
def test_malformed_labelme_names_the_file_and_the_shape(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], shapes: list[dict[str, object]], message: str
) -> None:
    src = _labelme(tmp_path / "lm", shapes)
    assert data_main(["import-labelme", str(src), "--label", "weed", "--out", str(tmp_path / "o.json")]) == 2
    err = capsys.readouterr().err
    assert str(src) in err and message in err


def test_compressed_rle_matches_hand_encoded_values_and_round_trips() -> None:
    assert rle_counts_from_string("5") == [5]
    assert rle_counts_from_string("3X1") == [3, 40]
    assert rle_counts_from_string("123O") == [1, 2, 3, 1]  # the fourth count is a delta of -1 to the second
    rng = np.random.default_rng(0)
    for _ in range(20):
        mask = rng.random((17, 23)) < rng.random()
        counts = rle_encode(mask)["counts"]
        s = rle_counts_to_string(counts)
        assert rle_counts_from_string(s) == counts
        assert np.array_equal(segmentation_decode({"size": [17, 23], "counts": s}, 17, 23), mask)
    with pytest.raises(DatasetError, match="ends inside a number"):
        rle_counts_from_string("X")


def test_coco_polygons_and_compressed_rle_load_and_categories_are_honoured(tmp_path: Path) -> None:
    mask = np.zeros((40, 50), bool)
    mask[10:20, 5:25] = True
    doc = {
        "images": [{"id": 7, "file_name": "x.jpg", "width": 50, "height": 40}],
        "annotations": [
            {
                "id": 1,
                "image_id": 7,
                "category_id": 3,
                "bbox": [5, 10, 20, 10],
                "segmentation": [[5, 10, 25, 10, 25, 20, 5, 20]],
            },
            {
                "id": 2,
                "image_id": 7,
                "category_id": 3,
                "bbox": [5, 10, 20, 10],
                "segmentation": {
                    "size": [40, 50],
                    "counts": rle_counts_to_string(rle_encode(mask)["counts"]),
                },
            },
            {"id": 3, "image_id": 7, "category_id": 4, "bbox": [0, 0, 3, 3]},
        ],
        "categories": [{"id": 3, "name": "weed"}, {"id": 4, "name": "crop"}],
    }
    path = tmp_path / "c.json"
    path.write_text(json.dumps(doc))
    with pytest.raises(DatasetError, match="2 categories"):
        load_coco(path)
    (rec,) = load_coco(path, category="weed")
    assert len(rec.instances) == 2
    poly, rle = (inst.mask for inst in rec.instances)
    assert poly is not None and rle is not None
    assert np.array_equal(rle, mask)
    assert (poly & mask).sum() / (poly | mask).sum() > 0.8  # a polygon rasterised at pixel centres
    with pytest.raises(DatasetError, match="no category named 'tree'"):
        load_coco(path, category="tree")
    doc["annotations"][0]["segmentation"] = {"size": [10, 10], "counts": [100]}
    path.write_text(json.dumps(doc))
    with pytest.raises(
        DatasetError, match=r"annotations\[0\]: RLE size \[10, 10\] is not the image's \[40, 50\]"
    ):
        load_coco(path, category="weed")


def test_components_join_leaves_split_by_a_thin_gap() -> None:
    m = np.zeros((30, 40), bool)
    m[5:25, 5:15] = True
    m[5:25, 17:27] = True  # 2 px gap
    assert len(components(m, min_area_px=10, merge_px=0)) == 2
    (joined,) = components(m, min_area_px=10, merge_px=2)
    assert joined.sum() == m.sum()  # the plant's own pixels, not the closing's


def test_the_carrot_weed_photos_import(tmp_path: Path) -> None:
    if not SHARED.is_dir():
        pytest.skip(f"{SHARED} is absent (../shared holds the carrot-weed photos)")
    out = tmp_path / "cw.json"
    assert (
        data_main(
            [
                "import-masks",
                "--images",
                str(SHARED / "images"),
                "--masks",
                str(SHARED / "masks"),
                "--class",
                "2",
                "--label",
                "weed",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    recs = load_coco(out)
    assert len(recs) == 39 and all((r.width, r.height) == (1200, 900) for r in recs)
    assert sum(len(r.instances) for r in recs) >= 39


def test_real_photo_sets_evaluate_with_the_colour_baseline_and_flag_derived_labels(
    mask_folder: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from train.cli_eval import main as eval_main

    ds = tmp_path / "all.json"
    assert (
        data_main(
            [
                "import-masks",
                "--images",
                str(mask_folder / "images"),
                "--masks",
                str(mask_folder / "masks"),
                "--class",
                "2",
                "--min-area-px",
                "50",
                "--out",
                str(ds),
            ]
        )
        == 0
    )
    out = tmp_path / "eval.json"
    assert eval_main(["baseline:exg-otsu", "--data", str(ds), "--out", str(out)]) == 0
    table = json.loads(out.read_text())["table"]
    # Green discs on soil: the colour index finds every weed (the small crop disc is under its area floor).
    assert table["detection"]["recall"] == 1.0
    assert table["mask_iou"]["n"] == 12 and table["mask_iou"]["mean"] > 0.5
    assert "derived from their masks" in table["labels"]
    assert "note: 12 plants have skeletons and centres derived" in capsys.readouterr().out
    assert eval_main(["baseline:magic", "--data", str(ds)]) == 2
    assert "unknown baseline" in capsys.readouterr().err


def test_predicted_mask_iou_pastes_the_map_at_its_offset() -> None:
    from train.evaluate import predicted_mask_iou
    from train.metrics import ModelPlant

    truth = np.zeros((20, 30), bool)
    truth[5:15, 10:20] = True
    prob = np.ones((10, 10), np.float32)
    plant = ModelPlant(
        box_xyxy_px=(10, 5, 20, 15), score=1.0, prob=prob, prob_offset_uv_px=(10, 5), decoded=None
    )
    assert predicted_mask_iou(truth, plant) == 1.0
    shifted = ModelPlant(
        box_xyxy_px=(15, 5, 25, 15), score=1.0, prob=prob, prob_offset_uv_px=(15, 5), decoded=None
    )
    assert predicted_mask_iou(truth, shifted) == pytest.approx(50 / 150)
    outside = ModelPlant(
        box_xyxy_px=(25, 15, 35, 25), score=1.0, prob=prob, prob_offset_uv_px=(25, 15), decoded=None
    )
    assert predicted_mask_iou(truth, outside) == 0.0
