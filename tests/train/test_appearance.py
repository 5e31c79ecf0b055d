import json
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest

from edge.cli import main as nutsedge
from train.materials.library import save_library
from train.materials.procedural import procedural_materials, render_nutsedge, render_turf
from train.synth.appearance import (
    PRESETS,
    AppearanceParams,
    camera_effects,
    cast_shadows,
    load_appearance,
    motion_blur,
    turf_hsv,
)
from train.synth.dataset import SynthConfig, synth_dataset
from train.synth.recombine import Placement, RecombineParams, recombine
from train.synth.sheet import appearance_caption

OFF = AppearanceParams()


@pytest.fixture(scope="module")
def templates():  # type: ignore[no-untyped-def]
    return [render_nutsedge(np.random.default_rng(i), f"t{i}") for i in range(3)]


@pytest.fixture(scope="module")
def turf() -> np.ndarray:
    return render_turf(400, 500, np.random.default_rng(9))


def _leaf_hsv(img, plant) -> np.ndarray:  # type: ignore[no-untyped-def]
    hsv = cv2.cvtColor(img.rgb, cv2.COLOR_RGB2HSV).astype(np.float32)
    core = cv2.erode(plant.mask.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    return np.median(hsv[core], axis=0)


def test_turf_like_leaves_take_the_turfs_colour(templates, turf) -> None:  # type: ignore[no-untyped-def]
    """With every plant recoloured to the turf, the leaves' median hue and value sit near the
    turf's; without, the procedural nutsedge is lighter and yellower than its turf."""
    place = [Placement(0, 0.3, (250.0, 200.0))]
    target = np.array(turf_hsv(turf))
    plain = recombine(turf, templates, np.random.default_rng(0), placements=place)
    like = recombine(
        turf,
        templates,
        np.random.default_rng(0),
        placements=place,
        appearance=replace(OFF, turf_like_share=1.0),
    )
    d_plain = np.abs(_leaf_hsv(plain, plain.plants[0]) - target)
    d_like = np.abs(_leaf_hsv(like, like.plants[0]) - target)
    assert d_plain[2] > 25, "the test needs a plant lighter than its turf"
    assert d_like[0] <= 6 and d_like[2] < 0.45 * d_plain[2], (d_plain, d_like)
    assert like.appearance["plants"][0]["turf_like"] is True
    # The labels do not move with the colour.
    assert np.array_equal(like.plants[0].mask, plain.plants[0].mask)


def test_scale_scales_mask_skeleton_and_keeps_the_centre(templates, turf) -> None:  # type: ignore[no-untyped-def]
    wide = np.pad(turf, ((300, 300), (300, 300), (0, 0)), mode="reflect")  # no plant cut by the border
    one = recombine(wide, templates, np.random.default_rng(0), placements=[Placement(1, 1.0, (550.0, 500.0))])
    big = recombine(
        wide,
        templates,
        np.random.default_rng(0),
        placements=[Placement(1, 1.0, (550.0, 500.0), scale=1.25)],
        appearance=OFF,
    )
    a1, a2 = one.plants[0].full_area_px, big.plants[0].full_area_px
    assert a2 / a1 == pytest.approx(1.25**2, rel=0.06)
    l1 = np.hypot(*(one.plants[0].skeleton_px[:, 2:] - one.plants[0].skeleton_px[:, :2]).T).sum()
    l2 = np.hypot(*(big.plants[0].skeleton_px[:, 2:] - big.plants[0].skeleton_px[:, :2]).T).sum()
    assert l2 / l1 == pytest.approx(1.25, rel=0.02)
    assert big.plants[0].center_px == pytest.approx(one.plants[0].center_px, abs=1e-3)


def test_drawn_scale_and_clusters(templates, turf) -> None:  # type: ignore[no-untyped-def]
    look = replace(OFF, scale=(0.8, 1.25), cluster_share=1.0)
    img = recombine(turf, templates, np.random.default_rng(4), n_plants=5, appearance=look)
    scales = [p["scale"] for p in img.appearance["plants"]]
    assert all(0.8 <= s <= 1.25 for s in scales) and len(set(scales)) > 1
    # Every plant after the first was put against an earlier one: each has a near neighbour.
    centres = np.array([p.center_px for p in img.plants])
    d = np.hypot(*(centres[:, None] - centres[None]).transpose(2, 0, 1))
    np.fill_diagonal(d, np.inf)
    assert np.all(d.min(axis=1) < 200)


def test_same_seed_same_image_and_looks(templates, turf) -> None:  # type: ignore[no-untyped-def]
    a = recombine(turf, templates, np.random.default_rng(7), n_plants=3, appearance=PRESETS["randomised"])
    b = recombine(turf, templates, np.random.default_rng(7), n_plants=3, appearance=PRESETS["randomised"])
    assert np.array_equal(a.rgb, b.rgb) and a.appearance == b.appearance and a.jpeg_quality == b.jpeg_quality
    assert 60 <= (a.jpeg_quality or 0) <= 95


def test_cast_shadows_darken_about_the_cover(turf) -> None:  # type: ignore[no-untyped-def]
    flat = np.full((320, 480, 3), 200, np.uint8)
    out = cast_shadows(flat, np.random.default_rng(1), darkening=0.5, cover=0.3)
    dark = out[:, :, 1] < 150
    assert 0.2 < dark.mean() < 0.4
    assert out[:, :, 1][dark].mean() < 120  # ~half the light inside
    assert out[dark][:, 2].mean() > out[dark][:, 0].mean()  # bluer in the shade


def test_motion_blur_is_along_v_only() -> None:
    img = np.zeros((60, 60, 3), np.uint8)
    img[30, :] = 255  # a horizontal line: blurred along v it spreads over rows
    img[:, 30] = 255  # a vertical line: unchanged by a v blur
    out = motion_blur(img, 7)
    assert (out[:, 10, 0] > 0).sum() == 7
    assert (out[10, :, 0] > 0).sum() == 1


def test_camera_effects_record_what_they_drew(turf) -> None:  # type: ignore[no-untyped-def]
    look = replace(OFF, gain=(0.7, 0.7), noise_sigma=(5.0, 5.0), speed_mps=(2.0, 2.0), jpeg_quality=(70, 70))
    out, drawn = camera_effects(turf, np.random.default_rng(0), look)
    assert drawn["gain"] == 0.7 and drawn["jpeg_quality"] == 70
    assert drawn["motion_blur_px"] == pytest.approx(2.0 * 1.5e-3 * 1838, abs=0.1)
    assert out.mean() == pytest.approx(0.7 * turf.mean(), rel=0.05)
    assert "shadow_darkening" not in drawn  # share 0
    assert "gain 0.70" in appearance_caption(drawn)


def test_params_are_checked_and_files_name_the_key(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="turf_like_share"):
        AppearanceParams(turf_like_share=1.5)
    with pytest.raises(ValueError, match="gain"):
        AppearanceParams(gain=(1.2, 0.8))
    with pytest.raises(ValueError, match="unknown key"):
        AppearanceParams.from_mapping({"colour": 1})
    with pytest.raises(ValueError, match="noise_sigma: a \\[low, high\\] pair"):
        AppearanceParams.from_mapping({"noise_sigma": 3})
    assert load_appearance("paper") is None
    assert load_appearance("hard") == PRESETS["hard"]
    f = tmp_path / "look.toml"
    f.write_text('[appearance]\npreset = "randomised"\ngain = [0.9, 1.1]\n')
    got = load_appearance(str(f))
    assert got == replace(PRESETS["randomised"], gain=(0.9, 1.1))
    f.write_text('[appearance]\npreset = "nope"\n')
    with pytest.raises(ValueError, match="preset must be one of"):
        load_appearance(str(f))
    with pytest.raises(ValueError, match="neither a preset"):
        load_appearance(str(tmp_path / "missing.toml"))


def test_an_appearance_file_can_start_from_another_file(tmp_path: Path) -> None:
    """``preset = "other.toml"``: the other file's ranges (relative to this file), then this one's;
    a chain that goes round, a missing base and a base of the wrong type name the file."""
    (tmp_path / "sub").mkdir()
    (tmp_path / "base.toml").write_text('[appearance]\npreset = "randomised"\ngain = [0.9, 1.1]\n')
    child = tmp_path / "sub" / "child.toml"
    child.write_text('[appearance]\npreset = "../base.toml"\nnoise_sigma = [1.0, 2.0]\n')
    got = load_appearance(str(child))
    assert got == replace(PRESETS["randomised"], gain=(0.9, 1.1), noise_sigma=(1.0, 2.0))
    (tmp_path / "base.toml").write_text('[appearance]\npreset = "randomised"\ngian = [0.9, 1.1]\n')
    with pytest.raises(ValueError, match=r"base\.toml: appearance.*gian"):  # the file that holds the typo
        load_appearance(str(child))
    (tmp_path / "base.toml").write_text('[appearance]\npreset = "sub/child.toml"\n')
    with pytest.raises(
        ValueError, match=r"base\.toml: appearance\.preset goes round in a circle: .*child\.toml"
    ):
        load_appearance(str(child))
    child.write_text('[appearance]\npreset = "gone.toml"\n')
    with pytest.raises(ValueError, match=r"child\.toml: appearance\.preset: .*gone\.toml"):
        load_appearance(str(child))
    child.write_text("[appearance]\npreset = 3\n")
    with pytest.raises(ValueError, match=r"preset must be a preset name or a \.toml file"):
        load_appearance(str(child))


def test_the_negatives_file_is_edge_under_shadows_everywhere() -> None:
    """configs/appearance/negatives.toml (stage 9) says only what differs from edge.toml."""
    configs = Path(__file__).parents[2] / "configs/appearance"
    edge, neg = load_appearance(str(configs / "edge.toml")), load_appearance(str(configs / "negatives.toml"))
    assert edge is not None and neg is not None
    assert neg == replace(edge, cast_shadow_share=1.0, cast_shadow_cover=(0.15, 0.58))


def test_hard_preset_sits_past_the_training_ranges() -> None:
    train, hard = PRESETS["randomised"], PRESETS["hard"]
    assert hard.turf_like_share > train.turf_like_share
    assert hard.gain[0] < train.gain[0] and hard.gain[1] > train.gain[1]
    assert hard.speed_mps[1] > train.speed_mps[1] and hard.jpeg_quality[0] < train.jpeg_quality[0]
    assert hard.scale[1] > train.scale[1]


def test_stage5_wide_ranges_stay_inside_the_hard_preset() -> None:
    """configs/appearance/wide.toml (stage 5's third set) widens the training ranges, yet every
    range stays within the hard preset's and every share below it: the hard set is still held out."""
    wide = load_appearance(str(Path(__file__).parents[2] / "configs/appearance/wide.toml"))
    train, hard = PRESETS["randomised"], PRESETS["hard"]
    assert wide is not None and wide != train
    for key in ("turf_like_share", "specular_share", "cast_shadow_share", "cluster_share"):
        assert getattr(train, key) <= getattr(wide, key) < getattr(hard, key), key
    for key in ("leaf_hue_shift", "leaf_saturation_scale", "gain", "white_balance", "scale"):
        lo, hi = getattr(wide, key)
        assert getattr(hard, key)[0] < lo and hi < getattr(hard, key)[1], key
    assert wide.blades_per_plant[1] < hard.blades_per_plant[1]
    assert wide.speed_mps[1] < hard.speed_mps[1] and wide.jpeg_quality[0] > hard.jpeg_quality[0]


def test_dataset_records_the_appearance(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    templates, bgs = procedural_materials(n_templates=3, n_backgrounds=2, seed=1, patch_px=160)
    lib = tmp_path / "lib"
    save_library(lib, templates, bgs, sigma_px=4.0)
    cfg = SynthConfig(
        n_images=2,
        size_wh=(256, 192),
        background_pool=1,
        workers=1,
        recombine=RecombineParams(density_per_mpx=(40, 60)),
        appearance=PRESETS["randomised"],
    )
    synth_dataset(lib, tmp_path / "ds", cfg, progress=False)
    doc = json.loads((tmp_path / "ds" / "annotations.json").read_text())
    looks = [im["appearance"] for im in doc["images"]]
    assert all("plants" in look and "gain" in look for look in looks)
    config = json.loads((tmp_path / "ds" / "synth_config.json").read_text())
    assert config["appearance"]["turf_like_share"] == PRESETS["randomised"].turf_like_share
    # The CLI takes the preset and refuses an unknown one with a message.
    rc = nutsedge(
        [
            "synth",
            "images",
            "--library",
            str(lib),
            "--out",
            str(tmp_path / "ds2"),
            "-n",
            "1",
            "--size",
            "256x192",
            "--workers",
            "1",
            "--appearance",
            "sunny",
        ]
    )
    assert rc != 0
    assert "neither a preset" in capsys.readouterr().err
