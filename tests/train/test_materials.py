import base64
import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from train.materials.labelme import import_labelme, read_labelme
from train.materials.library import LibraryError, load_library, save_library, write_image
from train.materials.masks import derive_skeleton, import_mask_folder, read_class_mask
from train.materials.procedural import procedural_materials, render_nutsedge
from train.materials.sampling import brightness_strata, stratified_sample


def _photo(tmp_path: Path) -> Path:
    img = np.full((120, 160, 3), (40, 90, 30), np.uint8)
    cv2.line(img, (40, 60), (80, 20), (150, 200, 60), 8)
    cv2.line(img, (40, 60), (75, 95), (150, 200, 60), 8)
    path = tmp_path / "photo.png"
    write_image(path, img)
    return path


def _labelme(tmp_path: Path, shapes: list[dict], **extra: object) -> Path:
    _photo(tmp_path)
    doc = {
        "version": "5.2.1",
        "shapes": shapes,
        "imagePath": "photo.png",
        "imageHeight": 120,
        "imageWidth": 160,
    }
    doc.update(extra)
    path = tmp_path / "photo.json"
    path.write_text(json.dumps(doc))
    return path


PLANT = {"label": "nutsedge", "shape_type": "polygon", "points": [[30, 10], [90, 10], [90, 105], [30, 105]]}
OTHER = {
    "label": "nutsedge",
    "shape_type": "polygon",
    "points": [[110, 60], [150, 60], [150, 110], [110, 110]],
}


def test_labelme_plants_skeletons_and_boxes(tmp_path: Path) -> None:
    shapes = [
        PLANT,
        OTHER,
        {"label": "leaf", "shape_type": "linestrip", "points": [[80, 20], [40, 60], [75, 95]]},
        {"label": "box", "shape_type": "rectangle", "points": [[32, 12], [88, 100]]},
        {"label": "box", "shape_type": "rectangle", "points": [[2, 2], [20, 20]]},
    ]
    f = read_labelme(_labelme(tmp_path, shapes))
    assert len(f.plants) == 2 and len(f.loose_boxes) == 1
    first = f.plants[0]
    np.testing.assert_allclose(first.skeleton_px, [[80, 20, 40, 60], [40, 60, 75, 95]])
    assert first.box_xyxy_px == (32, 12, 88, 100)
    templates = import_labelme([tmp_path / "photo.json"]).templates
    assert templates[0].skeleton_source == "labelled"
    assert templates[0].center_px == pytest.approx((40 - 28, 60 - 8), abs=0.5)  # crop starts at (28, 8)
    # The second polygon has no skeleton: one is derived, and the template says so.
    assert templates[1].skeleton_source == "derived" and len(templates[1].skeleton_px) >= 1


def test_labelme_import_honours_labels(tmp_path: Path) -> None:
    crop = {**OTHER, "label": "crop"}
    path = _labelme(tmp_path, [PLANT, crop])
    with pytest.raises(
        LibraryError, match=r"'crop' ×1, 'nutsedge' ×1; choose the plants to import with --label"
    ):
        import_labelme([path])
    imp = import_labelme([path], label="nutsedge")
    assert [t.source for t in imp.templates] == ["photo.json#0"]
    assert imp.labels_seen == {"nutsedge": 1, "crop": 1}
    with pytest.raises(LibraryError, match="no polygon is labelled 'weed'"):
        import_labelme([path], label="weed")


def test_a_coarse_polygon_is_refined_to_its_plant_and_reported(tmp_path: Path) -> None:
    path = _labelme(tmp_path, [PLANT])  # a 60x95 box around two bright-green 8 px leaves on dark turf
    plain = import_labelme([path]).templates[0]
    imp = import_labelme([path], refine=True, patches_per_image=2, patch_px=24)
    refined = imp.templates[0]
    report = imp.refinements[refined.template_id]
    assert report["method"] == "exg-otsu"
    # the polygon is mostly turf: the refined alpha keeps the leaves only
    assert refined.mask.sum() < 0.5 * plain.mask.sum()
    rgb = refined.rgba[:, :, :3].astype(int)
    leaf = (rgb[:, :, 0] > 120) & (rgb[:, :, 1] > 170)
    assert (refined.mask & leaf).sum() >= 0.9 * (plain.mask & leaf).sum()
    assert report["kept_fraction"] == pytest.approx(refined.mask.sum() / plain.mask.sum(), abs=0.05)
    # background patches come from the photo outside the plant's polygon (with a margin)
    assert len(imp.backgrounds) == 2 and all(b.shape == (24, 24, 3) for b in imp.backgrounds)
    for b in imp.backgrounds:
        assert not ((b[:, :, 0] > 120) & (b[:, :, 1] > 170)).any()


def test_refinement_keeps_the_polygon_when_nothing_stands_out(tmp_path: Path) -> None:
    from train.materials.refine import refine_to_plant

    flat = np.full((40, 40, 3), (60, 120, 50), np.uint8)
    inside = np.zeros((40, 40), bool)
    inside[5:35, 5:35] = True
    mask, report = refine_to_plant(flat, inside)
    assert report.method == "polygon" and "too alike" in report.reason
    assert np.array_equal(mask, inside)


def test_labelme_embedded_image_data(tmp_path: Path) -> None:
    photo = _photo(tmp_path)
    data = base64.b64encode(photo.read_bytes()).decode()
    path = _labelme(tmp_path, [PLANT], imageData=data, imagePath="missing.png")
    assert read_labelme(path).image_rgb.shape == (120, 160, 3)


@pytest.mark.parametrize(
    ("shapes", "extra", "message"),
    [
        ([{"shape_type": "polygon", "points": [[1, 1], [2, 2]]}], {}, r"shapes\[0\]: needs at least 3"),
        ([{"shape_type": "polygon", "points": "oops"}], {}, r"shapes\[0\]"),
        ([{"shape_type": "hexagon", "points": [[1, 1]]}], {}, r"shapes\[0\]: shape_type 'hexagon'"),
        (
            [PLANT, {"shape_type": "line", "points": [[140, 5], [150, 8]]}],
            {},
            r"shapes\[1\]: this skeleton line lies in no polygon",
        ),
        ([PLANT], {"imagePath": "nope.png"}, "imagePath 'nope.png' not found"),
        ([PLANT], {"imageData": "!!!notbase64"}, "imageData"),
    ],
)
def test_labelme_errors_name_the_file_and_shape(
    tmp_path: Path, shapes: list, extra: dict, message: str
) -> None:
    path = _labelme(tmp_path, shapes, **extra)
    with pytest.raises(LibraryError, match=message) as info:
        read_labelme(path)
    assert "photo.json" in str(info.value)


def test_labelme_not_json_and_no_shapes(tmp_path: Path) -> None:
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(LibraryError, match="not JSON"):
        read_labelme(bad)
    bad.write_text(json.dumps({"imagePath": "x.png"}))
    with pytest.raises(LibraryError, match="missing list 'shapes'"):
        read_labelme(bad)


def _star_mask(h: int = 200, w: int = 200, leaves: int = 4) -> np.ndarray:
    m = np.zeros((h, w), np.uint8)
    for k in range(leaves):
        a = 2 * np.pi * k / leaves + 0.3
        cv2.line(m, (100, 100), (int(100 + 80 * np.cos(a)), int(100 + 80 * np.sin(a))), 1, 9)
    return m.astype(bool)


def test_derived_skeleton_finds_the_leaves_and_centre() -> None:
    seg, centre = derive_skeleton(_star_mask())
    assert len(seg) == 4
    assert centre == pytest.approx((100.5, 100.5), abs=3)
    tips = seg[:, 2:]
    assert np.all(np.hypot(tips[:, 0] - 100.5, tips[:, 1] - 100.5) > 65)
    empty, _ = derive_skeleton(np.zeros((10, 10), bool))
    assert len(empty) == 0


def test_mask_import_and_its_errors(tmp_path: Path) -> None:
    (tmp_path / "images").mkdir()
    (tmp_path / "masks").mkdir()
    rgb = np.full((200, 300, 3), 90, np.uint8)
    write_image(tmp_path / "images" / "a.jpg", rgb)
    cm = np.zeros((200, 300), np.uint8)
    cm[:, :200][_star_mask()] = 2
    cv2.imwrite(str(tmp_path / "masks" / "a.png"), cm)
    templates, bgs, ids = import_mask_folder(tmp_path / "images", tmp_path / "masks", class_id=2, patch_px=64)
    assert len(templates) == 1 and templates[0].skeleton_source == "derived"
    assert int(templates[0].mask.sum()) == int((cm == 2).sum())
    assert bgs and all(b.shape == (64, 64, 3) for b in bgs) and len(ids) == len(bgs)
    # A colour mask, a corrupt one, a size mismatch and a missing one are refused by name.
    cv2.imwrite(str(tmp_path / "masks" / "a.png"), np.zeros((200, 300, 3), np.uint8))
    with pytest.raises(LibraryError, match="single-channel"):
        import_mask_folder(tmp_path / "images", tmp_path / "masks", class_id=2)
    (tmp_path / "masks" / "a.png").write_bytes(b"not a png")
    with pytest.raises(LibraryError, match=r"a\.png: cannot be read"):
        import_mask_folder(tmp_path / "images", tmp_path / "masks", class_id=2)
    cv2.imwrite(str(tmp_path / "masks" / "a.png"), np.zeros((20, 30), np.uint8))
    with pytest.raises(LibraryError, match="mask is 30x20 but its photo is 300x200"):
        read_class_mask(tmp_path / "masks" / "a.png", (200, 300))
    (tmp_path / "masks" / "a.png").unlink()
    with pytest.raises(LibraryError, match=r"no mask a\.png"):
        import_mask_folder(tmp_path / "images", tmp_path / "masks", class_id=2)


def test_carrot_weed_photos_import(shared_dir: Path) -> None:
    root = shared_dir / "data" / "carrot-weed"
    templates, bgs, _ = import_mask_folder(
        root / "images", root / "masks", class_id=2, only=["IMG_3438", "IMG_3439"], min_area_px=400
    )
    assert len(templates) >= 2
    assert all(t.skeleton_source == "derived" and len(t.skeleton_px) >= 1 for t in templates)
    assert bgs, "soil patches free of plants exist in these photos"


def test_library_round_trip_and_errors(tmp_path: Path) -> None:
    templates, bgs = procedural_materials(n_templates=2, n_backgrounds=1, seed=5, patch_px=128)
    save_library(tmp_path / "lib", templates, bgs, sigma_px=4.0)
    lib = load_library(tmp_path / "lib")
    assert [t.template_id for t in lib.templates] == ["p0000", "p0001"]
    np.testing.assert_array_equal(lib.templates[0].rgba, templates[0].rgba)
    np.testing.assert_allclose(lib.templates[1].skeleton_px, templates[1].skeleton_px, atol=0.01)
    assert lib.sigma_px == 4.0 and lib.backgrounds[0].shape == (128, 128, 3)
    with pytest.raises(LibraryError, match="no manifest"):
        load_library(tmp_path / "nothing")
    (tmp_path / "lib" / "manifest.json").write_text(json.dumps({"format": "other", "version": 1}))
    with pytest.raises(LibraryError, match="expected 'nutsedge-library'"):
        load_library(tmp_path / "lib")


def test_procedural_plants_are_deterministic_and_labelled() -> None:
    a = render_nutsedge(np.random.default_rng(7), "a")
    b = render_nutsedge(np.random.default_rng(7), "a")
    np.testing.assert_array_equal(a.rgba, b.rgba)
    assert a.skeleton_source == "procedural" and 3 <= len(a.skeleton_px) <= 18
    m = a.mask
    # Every leaf's tip is nutsedge; the centre is where the leaves meet.
    for u1, v1, u2, v2 in a.skeleton_px:
        assert m[int(v1), int(u1)] or m[int(v2), int(u2)]
    assert m[int(a.center_px[1]), int(a.center_px[0])]


def test_stratified_sampling_is_proportional_and_seeded() -> None:
    rng = np.random.default_rng(0)
    values = np.concatenate([rng.normal(m, 2, n) for m, n in ((60, 40), (110, 30), (160, 20), (210, 10))])
    strata = brightness_strata(values, 4)
    assert sorted(np.bincount(strata).tolist()) == [10, 20, 30, 40]
    picked = stratified_sample(values, fraction=0.1, n_strata=4, seed=1)
    assert len(picked) == 10
    assert sorted(np.bincount(strata[picked], minlength=4).tolist()) == [1, 2, 3, 4]
    assert picked == stratified_sample(values, fraction=0.1, n_strata=4, seed=1)
    assert picked != stratified_sample(values, fraction=0.1, n_strata=4, seed=2)
    assert stratified_sample([], fraction=0.05) == []
    assert len(stratified_sample(values[:5], fraction=0.05)) == 1


def test_derived_skeletons_of_blobs_stay_inside_them() -> None:
    ellipse = np.zeros((120, 200), np.uint8)
    cv2.ellipse(ellipse, (100, 60), (70, 25), 20, 0, 360, 1, -1)
    arc = np.zeros((160, 160), np.uint8)  # a C: segments from its centre to its tips cross the gap
    cv2.ellipse(arc, (80, 80), (60, 60), 0, 40, 320, 1, 14)
    for m in (ellipse, arc):
        seg, _ = derive_skeleton(m.astype(bool))
        assert len(seg) >= 1
        t = np.linspace(0, 1, 50)[:, None]
        for s_ in seg:
            pts = s_[:2] + t * (s_[2:] - s_[:2])
            inside = m[
                np.clip(pts[:, 1].astype(int), 0, m.shape[0] - 1),
                np.clip(pts[:, 0].astype(int), 0, m.shape[1] - 1),
            ]
            assert inside.mean() >= 0.8
    seg, _ = derive_skeleton(ellipse.astype(bool))
    assert sum(np.hypot(*(s_[2:] - s_[:2])) for s_ in seg) > 110  # spans most of the 140 px axis
