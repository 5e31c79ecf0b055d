"""The mask losses of eq. (5) (CE) and eq. (6) (Bernoulli KL against P_S)."""

from __future__ import annotations

import math

import pytest
import torch
import torch.nn.functional as F

from train.model.losses import bernoulli_kl_with_logits, ce_mask_loss, kl_mask_loss, project_targets_on_boxes


def _hand_kl(p: float, logit: float) -> float:
    q = 1.0 / (1.0 + math.exp(-logit))
    term1 = 0.0 if p == 0 else p * math.log(p / q)
    term0 = 0.0 if p == 1 else (1 - p) * math.log((1 - p) / (1 - q))
    return term1 + term0


def test_kl_matches_hand_computed_values_including_p0_and_p1() -> None:
    logits = torch.tensor([0.0, 2.0, -1.5, 3.0, -4.0])
    p = torch.tensor([0.25, 1.0, 0.0, 0.6, 0.0])
    got = bernoulli_kl_with_logits(logits, p)
    want = torch.tensor([_hand_kl(float(a), float(b)) for a, b in zip(p, logits, strict=True)])
    assert torch.allclose(got, want, atol=1e-6), (got, want)
    # one value written out: p = 0.25, q = 0.5: 0.25 ln 0.5 + 0.75 ln 1.5
    assert abs(float(got[0]) - (0.25 * math.log(0.5) + 0.75 * math.log(1.5))) < 1e-6


def test_kl_is_non_negative_and_zero_where_prediction_equals_target() -> None:
    g = torch.Generator().manual_seed(0)
    logits = torch.randn(1000, generator=g) * 4
    p = torch.rand(1000, generator=g)
    assert float(bernoulli_kl_with_logits(logits, p).min()) >= -1e-6
    assert torch.allclose(
        bernoulli_kl_with_logits(logits, torch.sigmoid(logits)), torch.zeros(1000), atol=1e-5
    )


def test_kl_is_finite_for_extreme_logits() -> None:
    logits = torch.tensor([80.0, -80.0, 80.0, -80.0])
    p = torch.tensor([1.0, 0.0, 0.0, 1.0])
    v = bernoulli_kl_with_logits(logits, p)
    assert torch.isfinite(v).all()
    assert float(v[0]) < 1e-6 and float(v[1]) < 1e-6 and float(v[2]) > 79


def test_kl_gradient_equals_bce_gradient_soft_and_binary() -> None:
    g = torch.Generator().manual_seed(1)
    for p in (torch.rand(64, generator=g), (torch.rand(64, generator=g) > 0.5).float()):
        x1 = (torch.randn(64, generator=g) * 3).requires_grad_()
        x2 = x1.detach().clone().requires_grad_()
        bernoulli_kl_with_logits(x1, p).mean().backward()
        F.binary_cross_entropy_with_logits(x2, p).backward()
        assert x1.grad is not None and x2.grad is not None
        assert torch.allclose(x1.grad, x2.grad, atol=1e-7)
        assert torch.allclose(x1.grad, (torch.sigmoid(x1.detach()) - p) / 64, atol=1e-7)


def _roi_setup(
    binary: bool,
) -> tuple[torch.Tensor, list[torch.Tensor], list[torch.Tensor], list[torch.Tensor], list[torch.Tensor]]:
    g = torch.Generator().manual_seed(2)
    maps = torch.zeros(2, 40, 40)
    maps[0, 5:20, 5:25] = 1.0 if binary else 0.7
    maps[1, 20:38, 10:30] = 1.0 if binary else torch.rand(18, 20, generator=g)
    proposals = [torch.tensor([[4.0, 4.0, 26.0, 21.0], [9.0, 19.0, 31.0, 39.0], [0.0, 0.0, 30.0, 30.0]])]
    matched = [torch.tensor([0, 1, 0])]
    labels = [torch.tensor([1, 1])]
    logits = torch.randn(3, 2, 14, 14, generator=g).requires_grad_()
    return logits, proposals, [maps], labels, matched


def test_kl_equals_ce_value_and_gradient_on_binary_masks() -> None:
    logits, props, maps, labels, matched = _roi_setup(binary=True)
    kl = kl_mask_loss(logits, props, maps, labels, matched)
    (g_kl,) = torch.autograd.grad(kl, logits)
    ce = ce_mask_loss(logits, props, maps, labels, matched)
    (g_ce,) = torch.autograd.grad(ce, logits)
    # roi_align blurs the binary mask's edge into (0, 1): there the entropy term makes KL < CE,
    # but the gradients are identical everywhere.
    assert float(kl.detach()) <= float(ce.detach()) + 1e-6
    assert torch.allclose(g_kl, g_ce, atol=1e-8)
    assert float(g_kl[:, 0].abs().sum()) == 0.0  # only the matched class channel is supervised


def test_kl_mask_loss_is_mean_over_rois_and_pixels_of_projected_targets() -> None:
    logits, props, maps, labels, matched = _roi_setup(binary=False)
    tgt = torch.cat([project_targets_on_boxes(maps[0], props[0], matched[0], 14)])
    want = bernoulli_kl_with_logits(logits[:, 1], tgt).mean()
    got = kl_mask_loss(logits, props, maps, labels, matched)
    assert torch.allclose(got, want)


def test_projection_of_constant_ps_box_is_constant_inside() -> None:
    maps = torch.zeros(1, 50, 50)
    maps[0, 10:40, 10:40] = 0.7
    out = project_targets_on_boxes(maps, torch.tensor([[12.0, 12.0, 38.0, 38.0]]), torch.tensor([0]), 28)
    assert out.shape == (1, 28, 28)
    assert torch.allclose(out, torch.full_like(out, 0.7), atol=1e-6)


@pytest.mark.parametrize("loss", [kl_mask_loss, ce_mask_loss])
def test_no_rois_gives_zero_loss_still_in_the_graph(loss: object) -> None:
    assert callable(loss)
    logits = torch.zeros(0, 2, 28, 28, requires_grad=True)
    out = loss(
        logits,
        [torch.zeros(0, 4)],
        [torch.zeros(0, 1, 1)],
        [torch.zeros(0, dtype=torch.int64)],
        [torch.zeros(0, dtype=torch.int64)],
    )
    assert float(out.detach()) == 0.0 and out.requires_grad
    out.backward()
    out2 = loss(logits, [], [], [], [])
    assert float(out2.detach()) == 0.0


def test_kl_is_finite_for_targets_a_rounding_pushed_past_one_or_zero() -> None:
    """roi_align of a binary mask can give 1 + 1e-7; the NaN it caused stopped two real runs."""
    p = torch.tensor([1.0 + 1e-7, -1e-8, 1.0, 0.0])
    logits = torch.tensor([3.0, -3.0, 3.0, -3.0])
    kl = bernoulli_kl_with_logits(logits, p)
    assert torch.isfinite(kl).all()
    assert torch.allclose(kl, bernoulli_kl_with_logits(logits, p.clamp(0, 1)))
    masks = torch.zeros(1, 40, 40)
    masks[0, 7:31, 5:29] = 1.0
    boxes = torch.tensor([[5.3, 7.1, 28.7, 30.9], [0.0, 0.0, 39.0, 39.0]])
    tgt = project_targets_on_boxes(masks, boxes, torch.tensor([0, 0]), 28)
    logit = torch.full((2, 28, 28), 2.0)
    assert torch.isfinite(bernoulli_kl_with_logits(logit, tgt)).all()
