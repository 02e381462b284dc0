"""Monocular depth network and the scale-invariant log loss."""

from __future__ import annotations

import math

import pytest
import torch

from ucfnet.errors import ConfigError, InvalidInputError
from ucfnet.io.checkpoints import load_checkpoint, save_checkpoint
from ucfnet.losses.mono import silog_loss
from ucfnet.models.mono import MonoDepthNet


@pytest.fixture(scope="module")
def small_net() -> MonoDepthNet:
    torch.manual_seed(0)
    return MonoDepthNet(width=0.25, max_depth=10.0)


def test_depth_shape_and_range_at_odd_size(small_net: MonoDepthNet) -> None:
    depth = small_net(torch.rand(2, 3, 70, 103))
    assert depth.shape == (2, 70, 103)
    assert (depth > 0).all() and (depth < 10.0).all()


def test_config_and_checkpoint_round_trip(tmp_path, small_net: MonoDepthNet) -> None:
    assert small_net.config == {"width": 0.25, "max_depth": 10.0}
    path = save_checkpoint(tmp_path / "mono.pt", stereo=None, mono=small_net)
    loaded = load_checkpoint(path).mono
    assert isinstance(loaded, MonoDepthNet)
    image = torch.rand(1, 3, 37, 50)
    small_net.eval()
    with torch.no_grad():
        assert torch.allclose(loaded(image), small_net(image), atol=1e-5)
    small_net.train()


def test_bad_inputs() -> None:
    with pytest.raises(InvalidInputError, match="image"):
        MonoDepthNet(width=0.25)(torch.rand(1, 1, 32, 32))
    with pytest.raises(ConfigError, match="max_depth"):
        MonoDepthNet(width=0.25, max_depth=0.0)


def test_training_reduces_the_loss() -> None:
    torch.manual_seed(0)
    net = MonoDepthNet(width=0.25, max_depth=10.0)
    image = torch.rand(1, 3, 32, 48)
    target = torch.linspace(1.0, 8.0, 32).view(1, 32, 1).expand(1, 32, 48)  # depth grows downwards
    valid = torch.rand(1, 32, 48) < 0.5  # sparse labels, like pseudo-labels
    optimizer = torch.optim.Adam(net.parameters(), lr=1e-3)
    losses = []
    for _ in range(15):
        loss = silog_loss(net(image), target, valid)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        losses.append(loss.item())
    assert losses[-1] < 0.7 * losses[0]


def test_silog_hand_computed() -> None:
    pred = torch.tensor([1.0, math.e, 123.0])
    target = torch.tensor([1.0, 1.0, 1.0])
    valid = torch.tensor([True, True, False])
    # d = (0, 1): mean d² = 0.5, mean d = 0.5 → sqrt(0.5 − 0.85·0.25)
    assert silog_loss(pred, target, valid).item() == pytest.approx(math.sqrt(0.2875), rel=1e-6)
    assert silog_loss(pred, target, valid, lam=0.0).item() == pytest.approx(math.sqrt(0.5), rel=1e-6)


def test_silog_ignores_unlabelled_targets() -> None:
    pred = torch.tensor([2.0, 2.0, 2.0])
    target = torch.tensor([2.0, 0.0, float("nan")])
    assert silog_loss(pred, target, torch.ones(3, dtype=torch.bool)).item() < 1e-5


def test_silog_scale_invariance_with_lambda_one() -> None:
    generator = torch.Generator().manual_seed(0)
    pred = 1 + 9 * torch.rand(4, 8, 8, generator=generator)
    target = 1 + 9 * torch.rand(4, 8, 8, generator=generator)
    valid = torch.rand(4, 8, 8, generator=generator) > 0.3
    base = silog_loss(pred, target, valid, lam=1.0)
    assert silog_loss(3.7 * pred, target, valid, lam=1.0).item() == pytest.approx(base.item(), rel=1e-5)
    # with the paper's λ = 0.85 a global scale error is (partly) penalised
    assert silog_loss(3.7 * pred, target, valid).item() > silog_loss(pred, target, valid).item() + 1e-3


def test_silog_perfect_prediction_has_finite_gradients() -> None:
    target = torch.tensor([1.0, 2.0, 5.0])
    pred = target.clone().requires_grad_(True)
    loss = silog_loss(pred, target, torch.ones(3, dtype=torch.bool))
    loss.backward()
    assert loss.item() < 1e-5
    assert torch.isfinite(pred.grad).all()


def test_silog_zero_and_differentiable_without_labels() -> None:
    pred = torch.rand(2, 3, requires_grad=True)
    loss = silog_loss(pred, torch.ones(2, 3), torch.zeros(2, 3, dtype=torch.bool))
    assert loss.item() == 0.0
    loss.backward()
    assert torch.equal(pred.grad, torch.zeros_like(pred))


def test_silog_shape_mismatch() -> None:
    with pytest.raises(InvalidInputError, match="target_depth"):
        silog_loss(torch.ones(2, 3), torch.ones(3, 2), torch.ones(2, 3, dtype=torch.bool))
