"""Pixel-level uncertainty: the paper's toy examples (Fig. 4) and a brute-force comparison."""

from __future__ import annotations

import math

import pytest
import torch

from ucfnet.models.stereo.uncertainty import soft_argmin_and_uncertainty

TOY_HYPOTHESES = torch.tensor([2.0, 4.0, 6.0, 8.0, 10.0]).view(1, 5, 1, 1)


def _cost_from_probabilities(probabilities: list[float]) -> torch.Tensor:
    """A cost whose softmax(−cost) is exactly ``probabilities`` (+inf cost for probability 0)."""
    p = torch.tensor(probabilities, dtype=torch.float64)
    return (-torch.log(p)).view(1, -1, 1, 1)


@pytest.mark.parametrize(
    ("probabilities", "disparity", "uncertainty"),
    [
        ([0.0, 0.0, 1.0, 0.0, 0.0], 6.0, 0.0),  # (a) unimodal
        ([0.0, 0.0, 0.8, 0.2, 0.0], 6.4, 0.64),  # (b) predominantly unimodal
        ([0.0, 0.0, 0.7, 0.0, 0.3], 7.2, 3.36),  # (c) multi-modal
    ],
)
def test_paper_toy_examples(probabilities: list[float], disparity: float, uncertainty: float) -> None:
    d, u = soft_argmin_and_uncertainty(_cost_from_probabilities(probabilities), TOY_HYPOTHESES.double())
    assert d.shape == (1, 1, 1) and u.shape == (1, 1, 1)
    assert d.item() == pytest.approx(disparity, abs=1e-9)
    assert u.item() == pytest.approx(uncertainty, abs=1e-9)


def _brute_force(cost: torch.Tensor, hypotheses: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    batch, planes, height, width = cost.shape
    hyp = hypotheses.expand(batch, planes, height, width)
    d = torch.zeros(batch, height, width, dtype=torch.float64)
    u = torch.zeros_like(d)
    for b in range(batch):
        for y in range(height):
            for x in range(width):
                weights = [math.exp(-cost[b, k, y, x].item()) for k in range(planes)]
                total = sum(weights)
                p = [w / total for w in weights]
                mean = sum(pk * hyp[b, k, y, x].item() for k, pk in enumerate(p))
                d[b, y, x] = mean
                u[b, y, x] = sum(pk * (hyp[b, k, y, x].item() - mean) ** 2 for k, pk in enumerate(p))
    return d, u


@pytest.mark.parametrize("per_pixel", [False, True])
def test_matches_brute_force_on_random_costs(per_pixel: bool) -> None:
    generator = torch.Generator().manual_seed(3)
    cost = torch.randn(2, 6, 3, 4, generator=generator) * 3.0
    if per_pixel:
        low = torch.rand(2, 1, 3, 4, generator=generator) * 50.0
        hypotheses = low + torch.sort(torch.rand(2, 6, 3, 4, generator=generator) * 20.0, dim=1).values
    else:
        hypotheses = torch.arange(6.0).view(1, 6, 1, 1)
    d, u = soft_argmin_and_uncertainty(cost, hypotheses)
    d_ref, u_ref = _brute_force(cost, hypotheses)
    torch.testing.assert_close(d.double(), d_ref, atol=1e-4, rtol=1e-5)
    torch.testing.assert_close(u.double(), u_ref, atol=1e-3, rtol=1e-4)


def test_uncertainty_is_non_negative_and_differentiable() -> None:
    cost = torch.randn(1, 12, 5, 5) * 20.0  # sharp distributions: U close to 0
    cost.requires_grad_(True)
    hypotheses = torch.linspace(100.0, 111.0, 12).view(1, 12, 1, 1)
    d, u = soft_argmin_and_uncertainty(cost, hypotheses)
    assert (u >= 0).all()
    (d.sum() + u.sum()).backward()
    assert torch.isfinite(cost.grad).all() and cost.grad.abs().sum() > 0


def test_rejects_wrong_rank() -> None:
    with pytest.raises(ValueError, match=r"\(B, D, H, W\)"):
        soft_argmin_and_uncertainty(torch.zeros(4, 5, 5), torch.arange(4.0))
