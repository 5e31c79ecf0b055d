"""The whole-image plant-centre map (train/model/centre_map.py): target, loss, model wiring, and
a stage that trains it alone on frozen features."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any

import pytest
import torch

from train.model.builders import build_model, parameter_groups
from train.model.centre_map import (
    STRIDE_PX,
    CentreMapHead,
    centre_map_loss,
    centre_map_target,
    seed_proposals,
)
from train.model.config import ConfigError, ModelConfig
from train.training.step import LOSS_PART, set_trainable

torch.set_num_threads(1)


BASE = ModelConfig(
    backbone="efficientnet_lite0_fpn_s16_d8",
    norm="frozen",
    fpn_channels=32,
    input_width_px=128,
    input_height_px=96,
    box_score_thresh=0.0,
    detections_per_img=5,
    mask_head_channels=(16, 16),
    mask_predictor_channels=16,
    centre_head=True,
    centre_map=True,
)
"""A tiny d8 detector with the centre head and the centre map."""


def _cfg(**changes: Any) -> ModelConfig:
    return dataclasses.replace(BASE, **changes)


def _targets() -> list[dict[str, torch.Tensor]]:
    return [
        {
            "boxes": torch.tensor([[10.0, 10.0, 60.0, 70.0], [50.0, 20.0, 110.0, 80.0]]),
            "labels": torch.tensor([1, 1]),
            "masks": torch.zeros((2, 96, 128), dtype=torch.uint8),
            "has_mask": torch.tensor(True),
            "centres": torch.tensor([[35.0, 40.0], [80.0, 50.0]]),
        }
    ]


def test_the_target_is_one_at_each_centres_cell_and_a_gaussian_around_it() -> None:
    centres = torch.tensor([[35.0, 41.0], [float("nan"), float("nan")], [100.0, 10.0]])
    boxes = torch.tensor([[0.0, 0.0, 80.0, 80.0], [0.0, 0.0, 10.0, 10.0], [90.0, 0.0, 110.0, 20.0]])
    t = centre_map_target(centres, boxes, (12, 16), STRIDE_PX)
    assert t.shape == (12, 16)
    assert t[41 // 8, 35 // 8] == 1.0 and t[10 // 8, 100 // 8] == 1.0
    assert int(t.eq(1.0).sum()) == 2  # the NaN centre is left out
    # One cell right of the first centre: exp(-d²/2σ²), d in cells, σ = 0.06 · 80 / 8 clamped to 0.8.
    sigma = max(0.8, 0.06 * 80 / 8)
    d = (4 + 0.5) - 35 / 8 + 1  # cell 5's centre (5.5) minus the centre (4.375) in cells
    dv = 5.5 - 41 / 8
    assert float(t[5, 5]) == pytest.approx(math.exp(-(d * d + dv * dv) / (2 * sigma * sigma)), rel=1e-5)
    assert float(t[11, 0]) < 1e-6


def test_the_loss_rewards_the_target_and_is_finite_on_an_image_without_plants() -> None:
    t = centre_map_target(torch.tensor([[35.0, 41.0]]), torch.tensor([[0.0, 0.0, 80.0, 80.0]]), (12, 16), 8)
    good = torch.where(t[None] == 1.0, torch.tensor(4.0), torch.tensor(-6.0))
    flat = torch.full((1, 12, 16), -2.19)
    assert float(centre_map_loss(good, t[None])) < 0.2 * float(centre_map_loss(flat, t[None]))
    empty = centre_map_loss(flat, torch.zeros((1, 12, 16)))
    assert torch.isfinite(empty) and float(empty) > 0


def test_the_head_starts_at_the_prior_and_keeps_the_maps_size() -> None:
    head = CentreMapHead(32)
    out = head(torch.randn(2, 32, 12, 16))
    assert out.shape == (2, 12, 16)
    assert head.logits.bias is not None
    assert float(torch.sigmoid(head.logits.bias.detach())) == pytest.approx(0.1, rel=1e-4)


def test_the_model_gives_a_loss_in_training_and_a_probability_map_at_inference() -> None:
    torch.manual_seed(0)
    model = build_model(_cfg())
    assert len(parameter_groups(model)["centre_map"]) == 6
    model.train()
    losses = model([torch.rand(3, 96, 128)], _targets())
    assert "loss_centre_map" in losses and torch.isfinite(losses["loss_centre_map"])
    assert LOSS_PART["loss_centre_map"] == "centre_map"
    model.eval()
    with torch.no_grad():
        out = model([torch.rand(3, 96, 128)])[0]
    assert out["centre_map"].shape == (1, 96 // 8, 128 // 8)
    assert float(out["centre_map"].min()) >= 0.0 and float(out["centre_map"].max()) <= 1.0


def test_a_centre_map_needs_the_detail_map_and_a_mask_model() -> None:
    with pytest.raises(ConfigError, match="detail map"):
        build_model(_cfg(backbone="efficientnet_lite0_fpn_s16"))
    with pytest.raises(ConfigError, match="centre_map"):
        _cfg(architecture="faster_rcnn", centre_head=False)
    with pytest.raises(ConfigError, match="peak_threshold"):
        _cfg(centre_map_peak_threshold=1.0)


def test_training_the_centre_map_alone_changes_nothing_else(tmp_path: Path) -> None:
    torch.manual_seed(0)
    model = build_model(_cfg())
    set_trainable(model, ("centre_map",))
    trainable = {n for n, p in model.named_parameters() if p.requires_grad}
    assert trainable and all(n.startswith("roi_heads.centre_map_head.") for n in trainable)
    before = {k: v.clone() for k, v in model.state_dict().items()}
    opt = torch.optim.AdamW([p for p in model.parameters() if p.requires_grad], lr=1e-2)
    model.train()
    for _ in range(3):
        losses = model([torch.rand(3, 96, 128)], _targets())
        opt.zero_grad()
        losses["loss_centre_map"].backward()
        opt.step()
    after = model.state_dict()
    changed = {k for k in after if not torch.equal(after[k], before[k])}
    assert changed and all(k.startswith("roi_heads.centre_map_head.") for k in changed)
    # A detector checkpoint without the map loads with the map's prefix ignored.
    from train.model.weights import InitWeightsError, load_initial_weights

    plain = build_model(_cfg(centre_map=False))
    path = tmp_path / "plain.pt"
    torch.save(plain.state_dict(), path)
    with pytest.raises(InitWeightsError, match="centre_map_head"):
        load_initial_weights(build_model(_cfg()), path)
    report = load_initial_weights(build_model(_cfg()), path, ignore_prefixes=("roi_heads.centre_map_head",))
    assert report.missing_allowed and all(
        k.startswith("roi_heads.centre_map_head") for k in report.missing_allowed
    )


def test_an_image_with_a_plant_of_unknown_centre_gives_the_map_no_loss() -> None:
    torch.manual_seed(0)
    model = build_model(_cfg()).train()
    unknown = _targets()
    unknown[0]["centres"] = torch.tensor([[35.0, 40.0], [float("nan"), float("nan")]])
    losses = model([torch.rand(3, 96, 128)], unknown)
    assert float(losses["loss_centre_map"].detach()) == 0.0
    losses = model([torch.rand(3, 96, 128)], _targets())
    assert float(losses["loss_centre_map"].detach()) > 0.0


def test_old_configs_that_list_every_part_read_as_every_part_and_a_map_only_stage_needs_a_map() -> None:
    from train.training.config import PARTS, PARTS_BEFORE_CENTRE_MAP, config_from_dict, parse_config

    stage = {"name": "s", "train_json": "x.json", "train_parts": list(PARTS_BEFORE_CENTRE_MAP)}
    old_faster = {"model": {"architecture": "faster_rcnn", "backbone": "resnet18_fpn"}, "stages": [stage]}
    cfg = config_from_dict(old_faster)  # saved before the centre map existed: still loads
    assert cfg.stages[0].train_parts == PARTS
    with pytest.raises(ConfigError, match="model has none"):
        parse_config(
            {"model": {"backbone": "resnet18_fpn"}, "stages": [{**stage, "train_parts": ["centre_map"]}]},
            base_dir=Path("."),
        )


def test_seed_proposals_are_squares_on_the_strongest_peaks_clipped_to_the_image() -> None:
    probs = torch.zeros(1, 12, 16)
    probs[0, 2, 3] = 0.9  # cell centre (28, 20) input px
    probs[0, 8, 12] = 0.5  # (100, 68)
    probs[0, 8, 13] = 0.3  # beside the 0.5 peak: not a peak itself
    probs[0, 5, 8] = 0.1  # below the threshold
    seeds = seed_proposals(probs, [(96, 128)], stride_px=8, count=5, threshold=0.2, sides_px=(20, 60))
    assert len(seeds) == 1 and seeds[0].shape == (4, 4)
    centres = ((seeds[0][:, :2] + seeds[0][:, 2:]) / 2).tolist()
    assert centres[0] == [28.0, 20.0] and centres[1] == [100.0, 68.0]
    assert seeds[0][0].tolist() == [18.0, 10.0, 38.0, 30.0]
    assert seeds[0][2].tolist() == [0.0, 0.0, 58.0, 50.0]  # the 60 px square, clipped at 0
    one = seed_proposals(probs, [(96, 128)], stride_px=8, count=1, threshold=0.2, sides_px=(20,))
    assert one[0].tolist() == [[18.0, 10.0, 38.0, 30.0]]  # the strongest peak first
    none = seed_proposals(probs, [(96, 128)], stride_px=8, count=5, threshold=0.95, sides_px=(20,))
    assert none[0].shape == (0, 4)


def test_at_inference_the_box_head_also_sees_the_seed_proposals() -> None:
    torch.manual_seed(0)
    model = build_model(
        _cfg(centre_map_seeds=4, centre_map_seed_threshold=0.05, centre_map_seed_sides_px=(16, 48))
    )
    model.eval()
    with torch.no_grad():
        model.roi_heads.centre_map_head.logits.bias.fill_(0.0)  # every local maximum passes 0.05
    seen: list[int] = []
    hook = model.roi_heads.box_roi_pool.register_forward_pre_hook(
        lambda _m, args: seen.append(int(args[1][0].shape[0]))
    )
    image = torch.rand(3, 96, 128)
    with torch.no_grad():
        model([image])
    model.roi_heads.seed_count = 0
    with torch.no_grad():
        model([image])
    assert seen[0] - seen[1] == 4 * 2  # four peaks, two squares each, beside the RPN's own
    model.train()
    model.roi_heads.seed_count = 4
    hook.remove()
    losses = model([torch.rand(3, 96, 128)], _targets())  # training samples proposals as before
    assert torch.isfinite(losses["loss_classifier"])


def test_seeds_in_training_are_sampled_with_the_rpns_proposals_only_when_asked() -> None:
    torch.manual_seed(0)
    model = build_model(
        _cfg(
            centre_map_seeds=4,
            centre_map_seed_threshold=0.05,
            centre_map_seed_sides_px=(16, 48),
            centre_map_seeds_in_training=True,
        )
    )
    model.train()
    with torch.no_grad():
        model.roi_heads.centre_map_head.logits.bias.fill_(0.0)  # every local maximum passes 0.05
    heads = model.roi_heads
    sampled = heads.select_training_samples
    seen: list[torch.Tensor] = []

    def spy(proposals: list[torch.Tensor], targets: Any) -> Any:
        seen.append(proposals[0].detach().clone())
        return sampled(proposals, targets)

    heads.select_training_samples = spy  # type: ignore[method-assign]
    image = torch.rand(3, 96, 128)
    losses = model([image], _targets())
    heads.seed_in_training = False
    model([image], _targets())
    assert seen[0].shape[0] - seen[1].shape[0] == 4 * 2  # the RPN's, then four peaks' two squares
    assert torch.equal(seen[0][: seen[1].shape[0]], seen[1])
    sides = (seen[0][-8:, 2:] - seen[0][-8:, :2]).flatten().tolist()
    assert all(0 < side <= 48 for side in sides)  # the seed squares (clipped at the border)
    assert all(torch.isfinite(v) for v in losses.values())
    losses["loss_classifier"].backward()  # the seeds are cut from the graph: no map gradient here
    assert (
        heads.centre_map_head.logits.weight.grad is None or not heads.centre_map_head.logits.weight.grad.any()
    )


def test_seed_settings_are_checked() -> None:
    with pytest.raises(ConfigError, match="centre_map_seeds_in_training: needs"):
        _cfg(centre_map_seeds_in_training=True)
    with pytest.raises(ConfigError, match=r"centre_map_seeds: needs model\.centre_map"):
        _cfg(centre_map=False, centre_map_seeds=8)
    with pytest.raises(ConfigError, match="centre_map_seeds: must be in"):
        _cfg(centre_map_seeds=500)
    with pytest.raises(ConfigError, match="centre_map_seed_threshold"):
        _cfg(centre_map_seed_threshold=0.0)
    with pytest.raises(ConfigError, match="centre_map_seed_sides_px"):
        _cfg(centre_map_seed_sides_px=())
    cfg = ModelConfig.from_table(
        {"centre_map": True, "centre_map_seeds": 8, "centre_map_seed_sides_px": [32, 96]}
    )
    assert cfg.centre_map_seed_sides_px == (32, 96)
    with pytest.raises(ConfigError, match="centre_map_seed_sides_px"):
        ModelConfig.from_table({"centre_map": True, "centre_map_seed_sides_px": [32.5]})
