"""The training TOML: example configs parse, errors name their key path."""

from __future__ import annotations

import tomllib
from pathlib import Path

import pytest

from train.model.config import ConfigError
from train.training.config import config_from_dict, load_config, parse_config

CONFIGS = Path(__file__).resolve().parents[2] / "configs"


@pytest.mark.parametrize(
    "path", sorted([*CONFIGS.glob("*.toml"), *CONFIGS.glob("carrot_weed/*.toml")]), ids=lambda p: p.name
)
def test_example_configs_parse_and_round_trip(path: Path) -> None:
    cfg = load_config(path)
    assert cfg.stages and all(Path(p).is_absolute() for s in cfg.stages for p in s.train_json)
    assert config_from_dict(cfg.to_dict()) == cfg


def test_two_stage_edge_config_reads_as_the_paper_strategy() -> None:
    cfg = load_config(CONFIGS / "edge_kl_mbv3.toml")
    s1, s2 = cfg.stages
    assert "mask_head" not in s1.train_parts and "mask_head" in s2.train_parts
    assert s2.backbone_lr_mult < 1 and cfg.model.backbone == "mobilenet_v3_large_fpn"
    assert (cfg.model.input_width_px, cfg.model.input_height_px) == (640, 427)


def _doc() -> dict[str, object]:
    return tomllib.loads((CONFIGS / "tiny_test.toml").read_text())


@pytest.mark.parametrize(
    ("section", "key", "value", "message"),
    [
        ("model", "backbone", "r34", r"model\.backbone: must be one of .*got 'r34'"),
        ("model", "mask_loss", "l2", r"model\.mask_loss: must be one of"),
        ("model", "mask_resolution", 27, r"model\.mask_resolution: must be an even number"),
        ("model", "fpn_channels", "64", r"model\.fpn_channels: must be int, got '64'"),
        ("model", "bogus", 1, r"model: unknown key\(s\) \['bogus'\]"),
        ("train", "precision", "int8", r"train\.precision: must be one of"),
        ("train", "batch_size", 0, r"train\.batch_size: must be > 0, got 0"),
    ],
)
def test_bad_values_name_their_key_path(section: str, key: str, value: object, message: str) -> None:
    doc = _doc()
    table = doc[section]
    assert isinstance(table, dict)
    table[key] = value
    with pytest.raises(ConfigError, match=message):
        parse_config(doc, base_dir=CONFIGS)


def test_stage_errors_name_the_stage_index() -> None:
    doc = _doc()
    stages = doc["stages"]
    assert isinstance(stages, list)
    stages[1]["lr"] = -1.0
    with pytest.raises(ConfigError, match=r"stages\[1\]\.lr: must be > 0, got -1.0"):
        parse_config(doc, base_dir=CONFIGS)
    stages[1]["lr"] = 1e-3
    stages[0]["train_parts"] = ["backbone", "head"]
    with pytest.raises(ConfigError, match=r"stages\[0\]\.train_parts: must be one of"):
        parse_config(doc, base_dir=CONFIGS)
    stages[0]["train_parts"] = ["backbone"]
    del stages[0]["train_json"]
    with pytest.raises(ConfigError, match=r"stages\[0\]\.train_json: required key is missing"):
        parse_config(doc, base_dir=CONFIGS)


def test_missing_file_and_bad_toml(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="no such config file"):
        load_config(tmp_path / "nope.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[model\nbackbone = 1")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_config(bad)


def test_sigma_comes_from_the_library_unless_the_config_sets_it(tmp_path: Path) -> None:
    (tmp_path / "ds.json").write_text('{"info": {"sigma_px": 7.5}, "images": [], "annotations": []}')
    (tmp_path / "plain.json").write_text('{"images": [], "annotations": []}')
    stage = '[[stages]]\ntrain_json = "{}"\n'
    cfg = tmp_path / "c.toml"
    cfg.write_text(stage.format("ds.json"))
    assert load_config(cfg).train.sigma_px == 7.5
    cfg.write_text("[train]\nsigma_px = 12.0\n" + stage.format("ds.json"))
    assert load_config(cfg).train.sigma_px == 12.0
    cfg.write_text(stage.format("plain.json"))
    assert load_config(cfg).train.sigma_px == 12.0  # nothing recorded: the paper's default
    resolved = load_config(tmp_path / "c.toml")
    assert config_from_dict(resolved.to_dict()) == resolved


def test_lr_mult_by_prefix_reads_as_a_table_and_bad_entries_name_their_key() -> None:
    doc = _doc()
    stages = doc["stages"]
    assert isinstance(stages, list)
    stages[0]["lr_mult_by_prefix"] = {"backbone.detail": 10}
    cfg = parse_config(doc, base_dir=CONFIGS)
    assert cfg.stages[0].lr_mult_by_prefix == {"backbone.detail": 10.0}
    assert cfg.stages[1].lr_mult_by_prefix == {}
    assert config_from_dict(cfg.to_dict()) == cfg
    for bad in (10.0, {"backbone.detail": -1.0}, {"backbone.detail": "x"}, {"": 2.0}):
        stages[0]["lr_mult_by_prefix"] = bad
        with pytest.raises(ConfigError, match=r"stages\[0\]\.lr_mult_by_prefix"):
            parse_config(doc, base_dir=CONFIGS)
