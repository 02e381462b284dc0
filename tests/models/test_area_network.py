"""Area-level uncertainty network, its Fold-ASPP and gates, and the BCE target rule and loss."""

from __future__ import annotations

import math

import pytest
import torch

from ucfnet.errors import ConfigError, InvalidInputError, UCFNetError
from ucfnet.io.checkpoints import load_checkpoint, save_checkpoint
from ucfnet.losses.area import area_bce_loss, area_targets
from ucfnet.models.area.fold_aspp import FoldASPP
from ucfnet.models.area.gates import GateUnit
from ucfnet.models.area.network import AreaUncertaintyNet

HEIGHT, WIDTH = 70, 103


def _inputs(batch: int = 2, height: int = HEIGHT, width: int = WIDTH, seed: int = 0):
    generator = torch.Generator().manual_seed(seed)
    left = torch.rand(batch, 3, height, width, generator=generator)
    disparity = 60 * torch.rand(batch, height, width, generator=generator)
    sigma = 5 * torch.rand(batch, height, width, generator=generator) ** 4  # heavy-tailed like σ
    return left, disparity, sigma


@pytest.fixture(scope="module")
def small_net() -> AreaUncertaintyNet:
    torch.manual_seed(0)
    return AreaUncertaintyNet(width=0.25, disparity_scale=64.0)


def test_logits_and_probabilities_at_odd_size(small_net: AreaUncertaintyNet) -> None:
    left, disparity, sigma = _inputs()
    logits = small_net(left, disparity, sigma)
    assert logits.shape == (2, HEIGHT, WIDTH)
    assert torch.isfinite(logits).all()
    probability = small_net.probability(left, disparity, sigma)
    assert probability.shape == (2, HEIGHT, WIDTH)
    assert (probability > 0).all() and (probability < 1).all()


def test_gates_in_unit_interval_and_depend_on_input(small_net: AreaUncertaintyNet) -> None:
    small_net.eval()
    with torch.no_grad():
        _, gates_a = small_net.forward_with_gates(*_inputs(seed=1))
        left, disparity, sigma = _inputs(seed=2)
        _, gates_b = small_net.forward_with_gates(1 - left, disparity * 0.1, sigma * 10)
    small_net.train()
    assert gates_a.shape == (2, 5, 2)
    assert (gates_a > 0).all() and (gates_a < 1).all()
    assert (gates_a - gates_b).abs().max() > 1e-4


def test_gate_unit_is_a_pooled_sigmoid() -> None:
    gate = GateUnit(in_channels=16, hidden_channels=8).eval()
    with torch.no_grad():
        values = gate(torch.randn(3, 16, 5, 7))
    assert values.shape == (3, 2, 1, 1)
    assert (values > 0).all() and (values < 1).all()


@pytest.mark.parametrize("size", [(1, 1), (3, 5), (4, 4), (7, 2)])
def test_fold_aspp_keeps_spatial_size(size: tuple[int, int]) -> None:
    module = FoldASPP(in_channels=24, out_channels=32)
    out = module(torch.randn(1, 24, *size))  # batch of one in training mode: group norm copes
    assert out.shape == (1, 32, *size)


def test_fold_aspp_sees_the_whole_map() -> None:
    module = FoldASPP(in_channels=8, out_channels=16).eval()
    x = torch.randn(1, 8, 9, 9)
    y = x.clone()
    y[..., 0, 0] += 5.0
    with torch.no_grad():
        change = (module(x) - module(y)).abs()
    assert change[..., 8, 8].max() > 1e-6  # the far corner responds (image pooling branch)


def test_config_rebuilds_and_checkpoint_round_trip(tmp_path, small_net: AreaUncertaintyNet) -> None:
    assert small_net.config == {"width": 0.25, "disparity_scale": 64.0, "uncertainty_scale": 1.0}
    rebuilt = AreaUncertaintyNet(**small_net.config)
    assert sum(p.numel() for p in rebuilt.parameters()) == sum(p.numel() for p in small_net.parameters())
    path = save_checkpoint(tmp_path / "area.pt", stereo=None, area=small_net)
    loaded = load_checkpoint(path).area
    assert isinstance(loaded, AreaUncertaintyNet)
    small_net.eval()
    inputs = _inputs(batch=1, height=40, width=45)
    with torch.no_grad():
        assert torch.allclose(loaded(*inputs), small_net(*inputs), atol=1e-5)
    small_net.train()


def test_shape_errors_name_the_input(small_net: AreaUncertaintyNet) -> None:
    left, disparity, sigma = _inputs()
    with pytest.raises(InvalidInputError, match="disparity"):
        small_net(left, disparity[:, :-1], sigma)
    with pytest.raises(InvalidInputError, match="sigma"):
        small_net(left, disparity, sigma[:1])
    with pytest.raises(ValueError, match="left"):
        small_net(left[:, :1], disparity, sigma)
    assert issubclass(InvalidInputError, UCFNetError)


def test_bad_constructor_arguments() -> None:
    with pytest.raises(ConfigError, match="disparity_scale"):
        AreaUncertaintyNet(width=0.25, disparity_scale=0.0)


def test_heavy_tailed_sigma_stays_finite(small_net: AreaUncertaintyNet) -> None:
    left, disparity, sigma = _inputs(batch=1, height=33, width=34)
    sigma[..., :5, :5] = 1e4
    assert torch.isfinite(small_net(left, disparity, sigma)).all()


def test_area_targets_rule() -> None:
    pred = torch.tensor([[1.0, 2.0, 2.0, 3.0, 4.0, 5.0, 6.0]])
    gt = torch.tensor([[1.5, 4.0, 3.0, 0.0, float("nan"), 300.0, float("inf")]])
    target, valid = area_targets(pred, gt, delta=1.0, max_disp=192)
    # |err| = 0.5 → correct, 2 → wrong, exactly δ → correct; 0 / NaN / ≥ max_disp / inf → invalid
    assert target.tolist() == [[0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0]]
    assert valid.tolist() == [[True, True, True, False, False, False, False]]
    # without max_disp the 300 px ground truth counts; with δ = 3 only its 295 px error is wrong
    target_loose, valid_loose = area_targets(pred, gt, delta=3.0)
    assert target_loose.tolist() == [[0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0]]
    assert valid_loose.sum() == 4
    assert not target.requires_grad


def test_area_targets_checks_shapes() -> None:
    with pytest.raises(InvalidInputError, match="gt_disp"):
        area_targets(torch.zeros(2, 3), torch.zeros(3, 2))


def test_bce_over_valid_pixels_only() -> None:
    logits = torch.tensor([0.0, 2.0, 50.0], requires_grad=True)
    target = torch.tensor([1.0, 0.0, 0.0])
    valid = torch.tensor([True, True, False])
    loss = area_bce_loss(logits, target, valid)
    expected = (math.log(2.0) + math.log(1.0 + math.exp(2.0))) / 2
    assert loss.item() == pytest.approx(expected, rel=1e-6)
    loss.backward()
    assert logits.grad[2] == 0


def test_bce_is_zero_and_differentiable_without_valid_pixels() -> None:
    logits = torch.randn(2, 4, 4, requires_grad=True)
    loss = area_bce_loss(logits, torch.ones(2, 4, 4), torch.zeros(2, 4, 4, dtype=torch.bool))
    assert loss.item() == 0.0
    loss.backward()
    assert torch.equal(logits.grad, torch.zeros_like(logits))


def test_overfits_a_simple_error_mask() -> None:
    """A few dozen steps on one example learn "wrong where σ is high" far better than chance."""
    torch.manual_seed(0)
    size = 64
    left = torch.rand(1, 3, size, size)
    disparity = torch.full((1, size, size), 20.0)
    target = torch.zeros(1, size, size)
    target[:, 16:48, 8:40] = 1.0  # 25 % of the pixels are "wrong"
    sigma = 0.2 + 2.8 * target
    valid = torch.ones(1, size, size, dtype=torch.bool)
    net = AreaUncertaintyNet(width=0.25, disparity_scale=64.0)
    optimizer = torch.optim.Adam(net.parameters(), lr=1e-3)
    initial = area_bce_loss(net(left, disparity, sigma), target, valid).item()
    for _ in range(30):
        loss = area_bce_loss(net(left, disparity, sigma), target, valid)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    with torch.no_grad():
        logits = net(left, disparity, sigma)
    final = area_bce_loss(logits, target, valid).item()
    accuracy = ((logits > 0).float() == target).float().mean().item()
    assert final < 0.5 * initial
    assert accuracy > 0.9  # chance (always "correct") is 0.75
