"""UCFNet stereo network: shapes, training outputs, cascade parameters, activation switch,
input validation, the exactness of the fast kernels, and a short overfit run."""

from __future__ import annotations

import json

import pytest
import torch
import torch.nn.functional as F
from torch import nn

from ucfnet.errors import UCFNetError
from ucfnet.io.checkpoints import load_checkpoint, save_checkpoint
from ucfnet.losses.stereo import stereo_loss
from ucfnet.models.ops.conv3d import UpConv3d, conv3d
from ucfnet.models.ops.cost_volume import (
    dense_combined_volume,
    reference_dense_volume,
    reference_sampled_volume,
    sampled_combined_volume,
)
from ucfnet.models.stereo.cascade import CascadeStage, uniform_hypotheses
from ucfnet.models.stereo.layers import Activation, conv_bn, conv_bn_3d, deconv_bn_3d
from ucfnet.models.stereo.network import StereoNetworkError, UCFNet
from ucfnet.models.stereo.uncertainty import PIXEL_UNCERTAINTIES

SMALL = {"max_disp": 64, "width": 0.125}


@pytest.fixture(autouse=True)
def _one_thread() -> None:
    torch.set_num_threads(1)


def _synthetic_pair(height: int = 64, width: int = 128, seed: int = 0) -> tuple[torch.Tensor, ...]:
    """Random texture as the right view; the left view is it warped by a known smooth disparity,
    so left(x) = right(x − d(x)) exactly (up to interpolation)."""
    generator = torch.Generator().manual_seed(seed)
    texture = F.avg_pool2d(torch.rand(1, 3, height, width, generator=generator), 3, 1, 1)
    right = (texture - texture.amin()) / (texture.amax() - texture.amin())
    yy, xx = torch.meshgrid(torch.arange(height, dtype=torch.float32), torch.arange(width, dtype=torch.float32),
                            indexing="ij")
    disparity = 10.0 + 6.0 * torch.sin(xx / 20.0) * torch.cos(yy / 15.0)
    grid = torch.stack((2.0 * (xx - disparity) / (width - 1) - 1.0, 2.0 * yy / (height - 1) - 1.0), dim=-1)
    left = F.grid_sample(right, grid[None], mode="bilinear", align_corners=True, padding_mode="border")
    return left, right, disparity[None]


def test_output_shapes_at_odd_size() -> None:
    torch.manual_seed(0)
    model = UCFNet(**SMALL).eval()
    left, right = torch.rand(2, 3, 250, 371), torch.rand(2, 3, 250, 371)
    with torch.no_grad():
        out = model(left, right)
    assert set(out) == {"disparity", "disparity_unrefined", "uncertainty", "uncertainties"}
    assert set(out["uncertainties"]) == set(PIXEL_UNCERTAINTIES)
    for key in ("disparity", "disparity_unrefined", "uncertainty"):
        assert out[key].shape == (2, 250, 371)
        assert torch.isfinite(out[key]).all()
    assert (out["uncertainty"] >= 0).all()
    assert (out["disparity_unrefined"] >= 0).all() and (out["disparity_unrefined"] <= 64).all()
    # An untrained refinement module is the identity (its last convolution starts at zero).
    torch.testing.assert_close(out["disparity"], out["disparity_unrefined"])


def test_training_mode_returns_every_stage_and_trains_alpha_beta() -> None:
    torch.manual_seed(0)
    model = UCFNet(**SMALL).train()
    stages_modules = [model.stage2, model.stage1]
    for stage in stages_modules:
        assert stage.alpha.item() == 0.0 and stage.beta.item() == 0.0
        assert stage.alpha.requires_grad and stage.beta.requires_grad
    left, right, disparity = _synthetic_pair(64, 96)
    out = model(left, right)
    assert set(out["stages"]) == {"stage3", "stage2", "stage1", "refined"}
    for prediction in out["stages"].values():
        assert prediction.shape == (1, 64, 96)
    loss = stereo_loss(out["stages"], disparity, {"stage2": 1.0, "stage1": 1.0}, max_disp=64)
    loss.backward()
    for stage in stages_modules:
        assert stage.alpha.grad is not None and stage.alpha.grad.abs().item() > 0
        assert stage.beta.grad is not None and stage.beta.grad.abs().item() > 0
    # The refinement module is unused by this loss: trunk and refinement are separable.
    assert all(p.grad is None for p in model.refinement_parameters())


def test_without_refinement() -> None:
    model = UCFNet(**SMALL, refinement=False).train()
    out = model(torch.rand(1, 3, 32, 64, dtype=torch.float64), torch.rand(1, 3, 32, 64, dtype=torch.float64))
    assert set(out["stages"]) == {"stage3", "stage2", "stage1"}
    assert out["disparity"] is out["disparity_unrefined"]
    assert list(model.refinement_parameters()) == []


def test_parameter_groups_partition_the_model() -> None:
    model = UCFNet(**SMALL)
    trunk = {id(p) for p in model.trunk_parameters()}
    refinement = {id(p) for p in model.refinement_parameters()}
    assert trunk and refinement and not trunk & refinement
    assert trunk | refinement == {id(p) for p in model.parameters()}


def test_activation_switch_changes_outputs_not_weights() -> None:
    torch.manual_seed(0)
    model = UCFNet(**SMALL, activation="relu").eval()
    left, right = torch.rand(1, 3, 64, 64), torch.rand(1, 3, 64, 64)
    before = {k: v.clone() for k, v in model.state_dict().items()}
    with torch.no_grad():
        relu = model(left, right)["disparity"]
        model.set_activation("mish")
        mish = model(left, right)["disparity"]
    assert all(m.kind == "mish" for m in model.modules() if isinstance(m, Activation))
    assert model.config["activation"] == "mish"
    assert (relu - mish).abs().max() > 1e-3
    assert all(torch.equal(before[k], v) for k, v in model.state_dict().items())
    with pytest.raises(StereoNetworkError, match="activation"):
        model.set_activation("gelu")


def test_config_is_json_and_rebuilds_the_network(tmp_path) -> None:
    torch.manual_seed(0)
    model = UCFNet(max_disp=64, width=0.125, activation="relu", cascade_planes=(8, 4), refinement=True).eval()
    assert json.loads(json.dumps(model.config)) == {
        "max_disp": 64, "width": 0.125, "activation": "relu", "cascade_planes": [8, 4], "refinement": True,
        "pixel_uncertainty": "final_stage",
    }
    path = save_checkpoint(tmp_path / "model.pt", stereo=model)
    # the same weights give the same bytes (DVC hashes them), whatever the file is called
    assert save_checkpoint(tmp_path / "other-name.pt", stereo=model).read_bytes() == path.read_bytes()
    restored = load_checkpoint(path).stereo
    assert isinstance(restored, UCFNet) and restored.config == model.config
    left, right = torch.rand(1, 3, 32, 64), torch.rand(1, 3, 32, 64)
    with torch.no_grad():
        torch.testing.assert_close(restored(left, right)["disparity"], model(left, right)["disparity"])


def test_pixel_uncertainty_read_outs(tmp_path) -> None:
    """cascade = the three stages' σ, each upsampled to full-resolution pixels, summed; the read-out
    picks the "uncertainty" output only (disparity and weights untouched) and travels in the checkpoint;
    a checkpoint written before the option existed rebuilds with final_stage."""
    torch.manual_seed(0)
    model = UCFNet(**SMALL).eval()
    captured = {}
    model.stage2.register_forward_pre_hook(lambda module, args: captured.__setitem__(8, args[3]))
    model.stage1.register_forward_pre_hook(lambda module, args: captured.__setitem__(4, args[3]))
    model.stage1.register_forward_hook(lambda module, args, out: captured.__setitem__(2, out[1]))
    left, right = torch.rand(1, 3, 40, 70), torch.rand(1, 3, 40, 70)  # padded to 64 x 96: crop top, right

    def full_resolution(factor: int) -> torch.Tensor:
        up = F.interpolate(captured[factor].sqrt()[:, None], scale_factor=factor, mode="bilinear")[:, 0] * factor
        return up[:, up.shape[1] - 40:, :70]

    with torch.no_grad():
        final = model(left, right)
        expected = {factor: full_resolution(factor) for factor in (2, 4, 8)}
        model.set_pixel_uncertainty("cascade")
        cascade = model(left, right)
    torch.testing.assert_close(final["uncertainty"], expected[2])
    torch.testing.assert_close(cascade["uncertainty"], expected[2] + expected[4] + expected[8])
    assert (cascade["uncertainty"] >= final["uncertainty"]).all()
    assert torch.equal(cascade["disparity"], final["disparity"])
    for out in (final, cascade):
        torch.testing.assert_close(out["uncertainties"]["cascade"], cascade["uncertainty"])
        torch.testing.assert_close(out["uncertainties"]["final_stage"], final["uncertainty"])
    restored = load_checkpoint(save_checkpoint(tmp_path / "model.pt", stereo=model)).stereo
    assert restored.config["pixel_uncertainty"] == "cascade"
    legacy = {key: value for key, value in model.config.items() if key != "pixel_uncertainty"}
    assert UCFNet(**legacy).config["pixel_uncertainty"] == "final_stage"
    with pytest.raises(StereoNetworkError, match="pixel_uncertainty"):
        model.set_pixel_uncertainty("max")


@pytest.mark.parametrize(
    "kwargs",
    [{"max_disp": 100}, {"max_disp": 0}, {"max_disp": -32}, {"max_disp": "256"}, {"width": 0},
     {"activation": "tanh"}, {"cascade_planes": (16,)}, {"cascade_planes": (10, 12)},
     {"pixel_uncertainty": "max"}],
)
def test_bad_constructor_arguments(kwargs: dict) -> None:
    with pytest.raises(StereoNetworkError) as info:
        UCFNet(**{**SMALL, **kwargs})
    assert isinstance(info.value, UCFNetError) and isinstance(info.value, ValueError)
    assert next(iter(kwargs)) in str(info.value)


@pytest.mark.parametrize(
    ("left", "right", "message"),
    [
        (torch.rand(1, 3, 32, 64), torch.rand(1, 3, 32, 48), "same shape"),
        (torch.rand(1, 1, 32, 64), torch.rand(1, 1, 32, 64), r"\(B, 3, H, W\)"),
        (torch.rand(3, 32, 64), torch.rand(3, 32, 64), r"\(B, 3, H, W\)"),
        (torch.zeros(1, 3, 32, 64, dtype=torch.uint8), torch.zeros(1, 3, 32, 64, dtype=torch.uint8), "float"),
        ([[0.0]], torch.rand(1, 3, 32, 64), "torch.Tensor"),
    ],
)
def test_bad_inputs(left, right, message: str) -> None:
    model = UCFNet(**SMALL).eval()
    with pytest.raises(StereoNetworkError, match=message):
        model(left, right)


def test_parameter_count_matches_cfnet_plan() -> None:
    """Paper size: trunk within 5 % of CFNet's 23,051,396 (which also counts unused layers)."""
    with torch.device("meta"):
        model = UCFNet()
    trunk = sum(p.numel() for p in model.trunk_parameters())
    assert abs(trunk - 23_051_396) / 23_051_396 < 0.05


def test_dense_volume_matches_loop_reference() -> None:
    generator = torch.Generator().manual_seed(1)
    lg, rg = torch.randn(2, 8, 3, 9, generator=generator), torch.randn(2, 8, 3, 9, generator=generator)
    lc, rc = torch.randn(2, 3, 3, 9, generator=generator), torch.randn(2, 3, 3, 9, generator=generator)
    volume = dense_combined_volume(lg, rg, lc, rc, num_disparities=5, groups=4)
    expected = torch.zeros(2, 3 + 3 + 4, 5, 3, 9)
    for d in range(5):
        expected[:, :3, d, :, d:] = lc[..., d:]
        expected[:, 3:6, d, :, d:] = rc[..., : 9 - d]
        expected[:, 6:, d, :, d:] = (lg[..., d:] * rg[..., : 9 - d]).view(2, 4, 2, 3, 9 - d).mean(2)
    torch.testing.assert_close(volume, expected)
    torch.testing.assert_close(reference_dense_volume(lg, rg, lc, rc, num_disparities=5, groups=4), expected)


def test_sampled_volume_matches_dense_at_integer_hypotheses_and_interpolates() -> None:
    generator = torch.Generator().manual_seed(2)
    lg, rg = torch.randn(1, 8, 4, 10, generator=generator), torch.randn(1, 8, 4, 10, generator=generator)
    lc, rc = torch.randn(1, 2, 4, 10, generator=generator), torch.randn(1, 2, 4, 10, generator=generator)
    hypotheses = torch.arange(4.0).view(1, 4, 1, 1).expand(1, 4, 4, 10)
    sampled = sampled_combined_volume(lg, rg, lc, rc, hypotheses, groups=2)
    dense = dense_combined_volume(lg, rg, lc, rc, num_disparities=4, groups=2)
    observed = (torch.arange(10) >= torch.arange(4).view(-1, 1)).view(1, 1, 4, 1, 10)
    # Right-view and correlation channels agree everywhere; the dense volume also blanks the
    # left features where x − d is outside the image.
    torch.testing.assert_close(sampled[:, 2:-1], dense[:, 2:])
    torch.testing.assert_close(sampled[:, :2] * observed, dense[:, :2])
    torch.testing.assert_close(sampled[:, -1], hypotheses)
    # Half-pixel hypotheses: the average of the two neighbouring integer shifts (inside the image).
    half = sampled_combined_volume(lg, rg, lc, rc, torch.full((1, 1, 4, 10), 1.5), groups=2)
    whole = sampled_combined_volume(lg, rg, lc, rc, torch.arange(1.0, 3.0).view(1, 2, 1, 1).expand(1, 2, 4, 10), 2)
    torch.testing.assert_close(half[:, 2:4, 0, :, 2:], whole[:, 2:4, :, :, 2:].mean(2))


def _reference_sampled_volume(lg, rg, lc, rc, hypotheses, groups: int) -> torch.Tensor:
    """An independent construction for the gradient check: ``grid_sample`` along each row."""
    batch, planes, height, width = hypotheses.shape
    x = torch.arange(width, dtype=hypotheses.dtype)
    y = torch.arange(height, dtype=hypotheses.dtype).view(1, 1, -1, 1).expand_as(hypotheses)
    grid = torch.stack((2.0 * (x - hypotheses) / (width - 1) - 1.0, 2.0 * y / (height - 1) - 1.0), dim=-1)
    right = torch.cat((rg, rc), dim=1)
    warped = F.grid_sample(right, grid.view(batch, planes * height, width, 2), align_corners=True)
    warped = warped.view(batch, -1, planes, height, width)
    product = lg.unsqueeze(2) * warped[:, : lg.shape[1]]
    correlation = product.view(batch, groups, -1, planes, height, width).mean(2)
    return torch.cat((lc.unsqueeze(2).expand(-1, -1, planes, -1, -1), warped[:, lg.shape[1] :], correlation,
                      hypotheses.unsqueeze(1)), dim=1)


def test_sampled_volume_values_and_gradients_match_a_grid_sample_reference() -> None:
    generator = torch.Generator().manual_seed(3)
    inputs = [torch.randn(2, c, 4, 12, generator=generator, requires_grad=True) for c in (8, 8, 3, 3)]
    # real-valued hypotheses, some reaching past the left border (x − d < −1 reads zeros)
    hypotheses = (torch.rand(2, 5, 4, 12, generator=generator) * 9.0 + 0.05).requires_grad_()
    ours = sampled_combined_volume(*inputs, hypotheses, groups=4)
    grad = torch.randn(ours.shape, generator=generator)
    expected = torch.autograd.grad((ours * grad).sum(), [*inputs, hypotheses])
    for reference in (_reference_sampled_volume(*inputs, hypotheses, groups=4),
                      reference_sampled_volume(*inputs, hypotheses, groups=4)):
        torch.testing.assert_close(ours, reference)
        torch.testing.assert_close(torch.autograd.grad((reference * grad).sum(), [*inputs, hypotheses]), expected)


def test_search_range_and_uniform_hypotheses() -> None:
    stage = CascadeStage(gwc_groups=2, concat_channels=2, channels=4, planes=8, max_disparity=40.0)
    disparity = torch.full((1, 2, 2), 5.0)
    low, high = stage.search_range(disparity, torch.full((1, 2, 2), 16.0))
    # d̂ ± (α + 1)√U + β at the coarse scale (5 ± 4), ×2 at the finer one.
    torch.testing.assert_close(low, torch.full((1, 4, 4), 2.0))
    torch.testing.assert_close(high, torch.full((1, 4, 4), 18.0))
    low, high = stage.search_range(disparity, torch.zeros(1, 2, 2))
    assert torch.allclose(high - low, torch.full_like(low, 7.0))  # widened to N − 1 = 7 pixels
    hypotheses = uniform_hypotheses(torch.zeros(1, 1, 1), torch.full((1, 1, 1), 14.0), 8)
    torch.testing.assert_close(hypotheses.flatten(), torch.arange(0.0, 15.0, 2.0))


def test_fast_kernels_are_exact() -> None:
    """The sub-pixel transposed convolution equals ConvTranspose3d (values and gradients), and the
    eval-mode batch-norm folding equals conv → BN."""
    torch.manual_seed(0)
    up = UpConv3d(6, 4)
    x = torch.randn(1, 6, 3, 4, 5, requires_grad=True)
    reference = F.conv_transpose3d(x, up.weight, stride=2, padding=1, output_padding=1)
    ours = up(x)
    torch.testing.assert_close(ours, reference)
    grad = torch.randn_like(ours)
    gx, gw = torch.autograd.grad((ours * grad).sum(), (x, up.weight))
    rx, rw = torch.autograd.grad((reference * grad).sum(), (x, up.weight))
    torch.testing.assert_close(gx, rx)
    torch.testing.assert_close(gw, rw)
    for block, inputs in ((conv_bn(6, 4), x[:, :, 0]), (conv_bn_3d(6, 4), x), (deconv_bn_3d(6, 4), x)):
        norm: nn.Module = block.norm
        nn.init.uniform_(norm.weight, 0.5, 1.5)
        nn.init.uniform_(norm.bias, -1.0, 1.0)
        norm.running_mean.uniform_(-1.0, 1.0)
        norm.running_var.uniform_(0.5, 2.0)
        block.eval()
        torch.testing.assert_close(block(inputs), norm(block.conv(inputs)))


@pytest.mark.parametrize("width, stride", [(8, 1), (9, 1), (8, 2), (11, 2), (2, 1)])
def test_batch_one_volumes_convolve_exactly_in_width_halves(width: int, stride: int) -> None:
    """A small batch-1 volume that needs a gradient is convolved as two width halves (so the
    backward runs on oneDNN): values and gradients equal ``F.conv3d``'s, odd widths included."""
    torch.manual_seed(0)
    x = torch.randn(1, 5, 4, 6, width).contiguous(memory_format=torch.channels_last_3d).requires_grad_()
    weight = torch.randn(7, 5, 3, 3, 3, requires_grad=True)
    ours = conv3d(x, weight, None, (stride,) * 3, (1, 1, 1))
    reference = F.conv3d(x, weight, None, stride, 1)
    torch.testing.assert_close(ours, reference)
    grad = torch.randn_like(ours)
    torch.testing.assert_close(torch.autograd.grad((ours * grad).sum(), (x, weight)),
                               torch.autograd.grad((reference * grad).sum(), (x, weight)))


@pytest.mark.parametrize("batch, bias", [(1, False), (2, True)])
def test_pointwise_convolution_is_exact_and_keeps_gradients_channels_last(batch: int, bias: bool) -> None:
    """A 1×1×1 convolution of a channels-last volume (a matrix product over its memory) equals
    ``F.conv3d`` on values and gradients, and hands back a channels-last input gradient."""
    torch.manual_seed(0)
    x = torch.randn(batch, 6, 4, 5, 7).contiguous(memory_format=torch.channels_last_3d).requires_grad_()
    weight = torch.randn(3, 6, 1, 1, 1, requires_grad=True)
    b = torch.randn(3, requires_grad=True) if bias else None
    ours = conv3d(x, weight, b, (1, 1, 1), (0, 0, 0))
    reference = F.conv3d(x, weight, b, 1, 0)
    torch.testing.assert_close(ours, reference)
    assert ours.is_contiguous(memory_format=torch.channels_last_3d)
    grad = torch.randn_like(ours)
    leaves = (x, weight) + ((b,) if bias else ())
    ours_grads = torch.autograd.grad((ours * grad).sum(), leaves)
    torch.testing.assert_close(ours_grads, torch.autograd.grad((reference * grad).sum(), leaves), rtol=1e-5, atol=1e-4)
    assert ours_grads[0].is_contiguous(memory_format=torch.channels_last_3d)


def test_overfits_one_synthetic_pair() -> None:
    """A small network trained on one pair lowers its end-point error several-fold."""
    torch.manual_seed(0)
    left, right, disparity = _synthetic_pair()
    model = UCFNet(max_disp=64, width=0.25, refinement=False)
    optimizer = torch.optim.Adam(model.parameters(), lr=3e-3)
    weights = {"stage3": 0.5, "stage2": 0.7, "stage1": 1.0}

    def end_point_error() -> float:
        model.eval()
        with torch.no_grad():
            prediction = model(left, right)["disparity"]
        model.train()
        return (prediction - disparity)[..., 16:].abs().mean().item()  # right of the occluded border

    before = end_point_error()
    for _ in range(30):
        loss = stereo_loss(model(left, right)["stages"], disparity, weights, max_disp=64)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    after = end_point_error()
    assert after < before / 4, (before, after)


def test_inference_mish_equals_mish() -> None:
    from ucfnet.models.ops.norm_act import CHUNK_VALUES, mish_dense_

    generator = torch.Generator().manual_seed(4)
    x = torch.randn(2, 5, 3, 70, CHUNK_VALUES // 32, generator=generator) * 10.0
    x[0, 0, 0, 0, :4] = torch.tensor([-200.0, -90.0, 25.0, 1e4])
    for tensor in (x, x.contiguous(memory_format=torch.channels_last_3d), x[:, :, 0]):
        expected = F.mish(tensor)
        copy = tensor.clone()
        ours = mish_dense_(copy)
        torch.testing.assert_close(ours, expected, rtol=1e-6, atol=1e-6)
        assert ours.data_ptr() == copy.data_ptr() and ours.stride() == copy.stride()  # in place


def test_no_grad_fast_path_matches_autograd_path() -> None:
    """Without gradients the network takes the fast Mish; with them, F.mish. Same outputs up to
    float rounding (batch norms calibrated first, as in a trained network: an uncalibrated one
    amplifies rounding differences without bound)."""
    torch.manual_seed(0)
    model = UCFNet(**SMALL)
    left, right = torch.rand(1, 3, 64, 96), torch.rand(1, 3, 64, 96)
    for norm in model.modules():
        if isinstance(norm, nn.modules.batchnorm._BatchNorm):
            norm.momentum = None  # one batch → running statistics = its statistics
    with torch.no_grad():
        model.train()(left, right)
    model.eval()
    with torch.no_grad():
        fast = model(left, right)
    slow = model(left, right)
    for key in ("disparity", "uncertainty"):
        torch.testing.assert_close(fast[key], slow[key].detach(), rtol=0, atol=5e-3)
