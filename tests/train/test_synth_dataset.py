import json
from pathlib import Path

import numpy as np
import numpy.typing as npt
import pytest

from edge.cli import main as nutsedge
from train.coco import DatasetError, load_coco, rle_decode, rle_encode
from train.materials.library import save_library
from train.materials.procedural import procedural_materials
from train.synth.dataset import SynthConfig, merge_dataset, synth_dataset
from train.synth.recombine import RecombineParams
from train.synth.texture import efros_leung_exhaustive, synthesize_texture, tile_texture


@pytest.fixture(scope="module")
def library(tmp_path_factory: pytest.TempPathFactory) -> Path:
    templates, bgs = procedural_materials(n_templates=4, n_backgrounds=2, seed=1, patch_px=160)
    lib = tmp_path_factory.mktemp("lib")
    save_library(lib, templates, bgs, sigma_px=4.0)
    return lib


CFG = dict(size_wh=(256, 192), background_pool=2, seed=3, recombine=RecombineParams(density_per_mpx=(40, 80)))


def test_dataset_views_and_contract(library: Path, tmp_path: Path) -> None:
    summary = synth_dataset(library, tmp_path, SynthConfig(n_images=4, workers=2, **CFG), progress=False)
    assert summary["images"] == 4 and summary["annotations"] > 4
    full = load_coco(tmp_path / "annotations.json")
    for view in ("annotations.json", "coco_sb.json", "coco_sp.json"):  # the library's fitted σ travels along
        assert json.loads((tmp_path / view).read_text())["info"]["sigma_px"] == 4.0
    sb = json.loads((tmp_path / "coco_sb.json").read_text())
    sp = json.loads((tmp_path / "coco_sp.json").read_text())
    assert {im["annotation_level"] for im in sb["images"]} == {"mask"}
    assert {im["annotation_level"] for im in sp["images"]} == {"skeleton"}
    assert all("segmentation" in a and "skeleton" not in a for a in sb["annotations"])
    assert all("skeleton" in a and "segmentation" not in a for a in sp["annotations"])
    for rec in full:
        assert rec.path.exists() and (rec.width, rec.height) == (256, 192)
        for inst in rec.instances:
            assert inst.mask is not None and inst.mask.shape == (192, 256) and inst.mask.any()
            x, y, w, h = inst.box_xywh_px
            assert x >= 0 and x + w <= 256 + 1e-3 and y >= 0 and y + h <= 192 + 1e-3
            assert len(inst.skeleton_px) >= 1 and inst.center_px is not None


def test_shards_merge_into_the_same_dataset_and_resume_fills_gaps(library: Path, tmp_path: Path) -> None:
    whole, parts = tmp_path / "whole", tmp_path / "parts"
    synth_dataset(library, whole, SynthConfig(n_images=4, workers=1, **CFG), progress=False)
    for k in range(2):
        synth_dataset(library, parts, SynthConfig(n_images=4, workers=1, shard=(k, 2), **CFG), progress=False)
    for name in ("images/000001.jpg", "images/000002.jpg", "labels/000003.json"):
        assert (whole / name).read_bytes() == (parts / name).read_bytes(), name
    assert json.loads((whole / "annotations.json").read_text()) == json.loads(
        (parts / "annotations.json").read_text()
    )
    # Losing an image's files and re-running makes exactly that image again.
    before = (whole / "images/000002.jpg").read_bytes()
    (whole / "labels/000002.json").unlink()
    (whole / "images/000002.jpg").unlink()
    summary = synth_dataset(library, whole, SynthConfig(n_images=4, workers=1, **CFG), progress=False)
    assert summary["made_now"] == 1 and (whole / "images/000002.jpg").read_bytes() == before
    assert merge_dataset(whole)["images"] == 4


def test_zero_plant_images_and_empty_library(library: Path, tmp_path: Path) -> None:
    cfg = {**CFG, "recombine": RecombineParams(density_per_mpx=(0, 0))}
    summary = synth_dataset(
        library, tmp_path / "none", SynthConfig(n_images=2, workers=1, **cfg), progress=False
    )
    assert summary == {**summary, "images": 2, "annotations": 0}
    assert all(rec.instances == () for rec in load_coco(tmp_path / "none" / "annotations.json"))
    empty = tmp_path / "emptylib"
    _, bgs = procedural_materials(n_templates=0, n_backgrounds=1, seed=0, patch_px=128)
    save_library(empty, [], bgs)
    with pytest.raises(ValueError, match="no nutsedge templates"):
        synth_dataset(empty, tmp_path / "x", SynthConfig(n_images=1, **CFG), progress=False)


def test_config_is_validated() -> None:
    with pytest.raises(ValueError, match="shard"):
        SynthConfig(n_images=1, shard=(2, 2))
    with pytest.raises(ValueError, match="at least 64x64"):
        SynthConfig(n_images=1, size_wh=(10, 10))


def test_rle_round_trip_and_corrupt_rle() -> None:
    rng = np.random.default_rng(0)
    for shape in ((5, 7), (1, 1), (30, 20)):
        m = rng.random(shape) > 0.6
        np.testing.assert_array_equal(rle_decode(rle_encode(m)), m)
    starts_on = np.ones((3, 3), bool)
    assert rle_encode(starts_on)["counts"][0] == 0
    with pytest.raises(DatasetError, match="sum to"):
        rle_decode({"size": [2, 2], "counts": [1, 1]})
    with pytest.raises(DatasetError, match="not an uncompressed COCO RLE"):
        rle_decode({"counts": "abc"})


def test_coco_contract_errors(tmp_path: Path) -> None:
    p = tmp_path / "c.json"
    p.write_text(
        json.dumps(
            {
                "images": [
                    {"id": 1, "file_name": "a.jpg", "width": 4, "height": 4, "annotation_level": "pixels"}
                ],
                "annotations": [],
            }
        )
    )
    with pytest.raises(DatasetError, match=r"images\[0\]: annotation_level 'pixels'"):
        load_coco(p)
    p.write_text(json.dumps({"images": [], "annotations": [{"image_id": 1}]}))
    with pytest.raises(DatasetError, match=r"annotations\[0\]: needs image_id and bbox"):
        load_coco(p)


def test_texture_synthesis_is_seamless_and_seeded() -> None:
    _, bgs = procedural_materials(n_templates=0, n_backgrounds=2, seed=4, patch_px=160)
    a = synthesize_texture(bgs, (200, 300), np.random.default_rng(1))
    b = synthesize_texture(bgs, (200, 300), np.random.default_rng(1))
    c = synthesize_texture(bgs, (200, 300), np.random.default_rng(2))
    assert a.shape == (200, 300, 3) and a.dtype == np.uint8
    np.testing.assert_array_equal(a, b)
    assert np.abs(a.astype(int) - c).mean() > 5
    # Seams: the quilt's jump across block boundaries is closer to the texture's own
    # neighbour differences than a tiling's is.
    tiled = tile_texture(bgs, (200, 320), np.random.default_rng(1))
    jump_tile = np.abs(tiled[:, 160].astype(int) - tiled[:, 159]).mean()
    own = np.abs(bgs[0][:, 81].astype(int) - bgs[0][:, 80]).mean()
    jump_quilt = np.mean([np.abs(a[:, x].astype(int) - a[:, x - 1]).mean() for x in range(88, 300, 88)])
    assert jump_quilt < jump_tile and jump_quilt < own * 1.6
    with pytest.raises(ValueError, match="at least one background"):
        synthesize_texture([], (10, 10), np.random.default_rng(0))
    with pytest.raises(ValueError, match="smaller than the 112 px block"):
        synthesize_texture([bgs[0][:50, :50]], (100, 100), np.random.default_rng(0))


def test_exhaustive_baseline_runs_on_a_tiny_crop() -> None:
    _, bgs = procedural_materials(n_templates=0, n_backgrounds=1, seed=4, patch_px=40)
    out = efros_leung_exhaustive(bgs[0], (6, 6), np.random.default_rng(0), neighbourhood_px=8)
    assert out.shape == (6, 6, 3)
    # Every synthesised pixel is a pixel of the source.
    src = {tuple(p) for p in bgs[0].reshape(-1, 3)}
    assert all(tuple(p) in src for p in out.reshape(-1, 3))


def test_cli_end_to_end(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    lib, out = tmp_path / "lib", tmp_path / "ds"
    assert (
        nutsedge(
            [
                "materials",
                "procedural",
                "--out",
                str(lib),
                "--templates",
                "3",
                "--backgrounds",
                "2",
                "--patch-px",
                "128",
            ]
        )
        == 0
    )
    assert (
        nutsedge(
            [
                "synth",
                "images",
                "--library",
                str(lib),
                "--out",
                str(out),
                "-n",
                "2",
                "--size",
                "200x150",
                "--workers",
                "1",
                "--background-pool",
                "1",
            ]
        )
        == 0
    )
    assert nutsedge(["synth", "sheet", str(out), "-n", "2"]) == 0
    assert (out / "contact_sheet.png").stat().st_size > 10_000
    assert (
        nutsedge(["synth", "images", "--library", str(tmp_path / "nolib"), "--out", str(out), "-n", "1"]) == 1
    )
    assert "no manifest" in capsys.readouterr().err
    assert nutsedge(["no-such-command"]) == 2


def test_coco_box_of_an_occluded_plant_is_its_visible_extent() -> None:
    """COCO's bbox is what can be seen: a square plant whose lower half a plant pasted above it
    hides gets the box of its visible half; the plant on top keeps its polygon's box B_T (eq. (2))."""
    from train.synth.dataset import image_record
    from train.synth.recombine import PastedPlant, SyntheticImage

    def square(x0: int, y0: int, x1: int, y1: int) -> npt.NDArray[np.bool_]:
        m = np.zeros((100, 120), bool)
        m[y0:y1, x0:x1] = True
        return m

    def plant(mask: npt.NDArray[np.bool_], full: int, box: tuple[float, float, float, float]) -> PastedPlant:
        x0, y0, x1, y1 = box
        return PastedPlant(
            template_id="t",
            mask=mask,
            full_area_px=full,
            box_xyxy_px=box,
            polygon_px=np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], np.float32),
            skeleton_px=np.array([[x0, y0, x1, y1]], np.float32),
            center_px=((x0 + x1) / 2, (y0 + y1) / 2),
            theta_rad=0.0,
        )

    lower_full = square(10, 10, 50, 50)
    upper = square(0, 30, 120, 100)  # hides rows 30..49 of the lower plant
    lower = plant(lower_full & ~upper, int(lower_full.sum()), (9.6, 9.7, 50.4, 50.2))
    top = plant(upper, int(upper.sum()), (0.0, 30.0, 120.0, 100.0))
    img = SyntheticImage(rgb=np.zeros((100, 120, 3), np.uint8), plants=(lower, top), value_scale=1.0)
    assert 0.4 < lower.occluded_fraction < 0.6
    anns = image_record(0, img, "0.png")["annotations"]
    assert anns[0]["bbox"] == pytest.approx([10.0, 10.0, 40.0, 20.0]), "the hidden half is not in the box"
    assert anns[1]["bbox"] == pytest.approx([0.0, 30.0, 120.0, 70.0])
    # Unoccluded: B_T exactly (sub-pixel polygon extent), as before.
    alone = SyntheticImage(
        rgb=img.rgb,
        plants=(plant(lower_full, int(lower_full.sum()), (9.6, 9.7, 50.4, 50.2)),),
        value_scale=1.0,
    )
    assert image_record(0, alone, "0.png")["annotations"][0]["bbox"] == pytest.approx([9.6, 9.7, 40.8, 40.5])
