"""The fused training-mode batch norm + activation equals BN then ReLU/Mish: outputs, gradients,
running statistics; and it keeps fewer tensors for the backward."""

from __future__ import annotations

import copy

import pytest
import torch
import torch.nn.functional as F

from ucfnet.models.ops.norm_act import mish
from ucfnet.models.stereo.layers import conv_bn_act, conv_bn_act_3d


def _conv_norm(block: torch.nn.Module) -> torch.nn.Module:
    return block[0] if isinstance(block, torch.nn.Sequential) else block


def _unfused(block: torch.nn.Module, x: torch.Tensor) -> torch.Tensor:
    """conv → nn.BatchNorm → F.relu / F.mish, for a ConvNormAct (or a ConvNorm: no activation)."""
    conv_norm = _conv_norm(block)
    z = conv_norm.norm(conv_norm.conv(x))
    if conv_norm is block:
        return z
    return F.relu(z) if block[1].kind == "relu" else F.mish(z)


@pytest.mark.parametrize("kind", ["relu", "mish", "identity"])
@pytest.mark.parametrize("dims", [2, 3])
@pytest.mark.parametrize("channels_last", [True, False])
def test_fused_norm_activation_matches_unfused(kind: str, dims: int, channels_last: bool) -> None:
    """On channels-last inputs the matrix-view batch norm runs, on contiguous ones PyTorch's."""
    torch.manual_seed(0)
    block = (conv_bn_act if dims == 2 else conv_bn_act_3d)(3, 5)
    if kind == "identity":  # a ConvNorm alone: conv → BN, no activation
        block = block[0]
    else:
        block[1].kind = kind
    ours_cn = _conv_norm(block)
    norm = ours_cn.norm
    torch.nn.init.uniform_(norm.weight, 0.5, 1.5)
    torch.nn.init.uniform_(norm.bias, -1.0, 1.0)
    reference = copy.deepcopy(block)
    ref_cn = _conv_norm(reference)
    shape = (2, 3, 6, 7) if dims == 2 else (2, 3, 4, 6, 7)
    memory_format = torch.channels_last if dims == 2 else torch.channels_last_3d
    x = (torch.randn(shape) * 3.0 + 1.0)
    x = (x.contiguous(memory_format=memory_format) if channels_last else x).requires_grad_()
    for _ in range(2):  # the second step checks the running-statistics update again
        ours, theirs = block(x), _unfused(reference, x)
        torch.testing.assert_close(ours, theirs)
        grad = torch.randn_like(ours)
        params = [ours_cn.conv.weight, norm.weight, norm.bias]
        ref_params = [ref_cn.conv.weight, ref_cn.norm.weight, ref_cn.norm.bias]
        torch.testing.assert_close(torch.autograd.grad((ours * grad).sum(), [x, *params]),
                                   torch.autograd.grad((theirs * grad).sum(), [x, *ref_params]),
                                   rtol=1e-5, atol=1e-4)
    for name in ("running_mean", "running_var", "num_batches_tracked"):
        torch.testing.assert_close(getattr(norm, name), getattr(ref_cn.norm, name))


def test_fused_mish_keeps_one_volume_fewer() -> None:
    block = conv_bn_act_3d(4, 4)
    x = torch.randn(1, 4, 4, 8, 8, requires_grad=True)

    def volumes_kept(forward) -> int:
        sizes: list[int] = []
        with torch.autograd.graph.saved_tensors_hooks(lambda t: sizes.append(t.numel()) or t, lambda t: t):
            forward(x)
        return sum(n == x.numel() for n in sizes)

    assert volumes_kept(block) == volumes_kept(lambda v: _unfused(block, v)) - 1


def test_mish_derivative_at_extremes() -> None:
    """The one-exponential Mish and its derivative stay finite and equal F.mish's far into both
    tails (normalised values from −150 to 150)."""
    block = conv_bn_act(1, 1, kernel=1)
    block[0].conv.weight.data.fill_(1.0)
    block[0].norm.weight.data.fill_(100.0)
    reference = copy.deepcopy(block)
    x = torch.tensor([-1.5, -0.3, -0.01, 0.0, 0.01, 0.3, 1.5]).view(1, 1, 1, 7).requires_grad_()
    ours, theirs = block(x), _unfused(reference, x)
    torch.testing.assert_close(ours, theirs)
    grad = torch.autograd.grad(ours.sum(), x)[0]
    assert torch.isfinite(grad).all()
    torch.testing.assert_close(grad, torch.autograd.grad(theirs.sum(), x)[0], rtol=1e-5, atol=1e-3)


@pytest.mark.parametrize("layout", ["contiguous", "channels_last", "strided"])
def test_mish_node_matches_stock_mish(layout: str) -> None:
    """Values and gradients of the one-exponential Mish equal F.mish's, on every memory layout
    (a strided, non-dense view takes F.mish itself)."""
    torch.manual_seed(0)
    x = torch.randn(2, 3, 4, 6, 300) * 6.0
    if layout == "channels_last":
        x = x.contiguous(memory_format=torch.channels_last_3d)
    elif layout == "strided":
        x = x[..., ::2]
    x.requires_grad_()
    grad = torch.randn_like(x).contiguous()  # a layout unlike x's: the node re-lays it out
    ours, theirs = mish(x), F.mish(x)
    torch.testing.assert_close(ours, theirs)
    assert ours.stride() == theirs.stride() or layout == "strided"
    torch.testing.assert_close(torch.autograd.grad((ours * grad).sum(), x),
                               torch.autograd.grad((theirs * grad).sum(), x), rtol=1e-5, atol=1e-5)
