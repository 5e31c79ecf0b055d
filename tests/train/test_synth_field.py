import json
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest

from edge.field import load_field
from train.materials.library import save_library
from train.materials.procedural import procedural_materials
from train.synth.appearance import AppearanceParams
from train.synth.field import FieldConfig, synth_field


@pytest.fixture(scope="module")
def library(tmp_path_factory: pytest.TempPathFactory) -> Path:
    templates, bgs = procedural_materials(n_templates=4, n_backgrounds=2, seed=1, patch_px=160)
    lib = tmp_path_factory.mktemp("lib")
    save_library(lib, templates, bgs, sigma_px=4.0)
    return lib


CFG = FieldConfig(length_m=0.6, width_m=0.3, px_per_m=1000.0, density_per_m2=30.0, lighting=0.0, seed=5)


def test_a_field_holds_its_plants_and_loads_on_the_edge(library: Path, tmp_path: Path) -> None:
    path = synth_field(tmp_path, CFG, library_dir=library)
    fld = load_field(path)
    assert len(fld.plants) >= 2
    for p in fld.plants:
        assert 0 <= p.center_m[0] <= CFG.length_m and abs(p.center_m[1]) <= CFG.width_m / 2
    assert json.loads(path.read_text())["appearance"] == "paper"


def test_hard_appearance_shades_the_ground_and_scales_the_plants(library: Path, tmp_path: Path) -> None:
    shade = replace(
        AppearanceParams(),
        cast_shadow_share=1.0,
        cast_shadow_cover=(0.5, 0.5),
        cast_shadow_darkening=(0.6, 0.6),
        scale=(1.3, 1.3),
    )
    plain = synth_field(tmp_path / "plain", CFG, library_dir=library)
    hard = synth_field(
        tmp_path / "hard", replace(CFG, appearance=shade, appearance_name="test"), library_dir=library
    )
    g_plain = cv2.imread(str(plain.parent / "field.jpg"))[:, :, 1].astype(float)
    g_hard = cv2.imread(str(hard.parent / "field.jpg"))[:, :, 1].astype(float)
    # The same turf (drawn before any plant), about half of it in shade at 40 % of the light.
    assert np.percentile(g_hard, 25) < 0.6 * np.percentile(g_plain, 25)
    assert np.percentile(g_hard, 90) == pytest.approx(np.percentile(g_plain, 90), rel=0.15)
    r_plain = np.median([p.radius_m for p in load_field(plain).plants])
    r_hard = np.median([p.radius_m for p in load_field(hard).plants])
    assert r_hard / r_plain == pytest.approx(1.3, rel=0.2)
    assert json.loads(hard.read_text())["appearance"] == "test"


def test_a_strip_too_long_for_one_image_is_refused_before_any_rendering() -> None:
    """36 m at 2 000 px/m is 72 000 px, past what a JPEG holds: refused at once, with the limit."""
    with pytest.raises(ValueError, match=r"at most 32\.8 m at this resolution"):
        FieldConfig(length_m=36.0, px_per_m=2000.0)
    assert FieldConfig(length_m=32.0, px_per_m=2000.0).length_m == 32.0
    with pytest.raises(ValueError, match="holds at most 65500 px"):
        FieldConfig(length_m=1.0, width_m=0.6, px_per_m=70000.0)
