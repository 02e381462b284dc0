"""The fused training-mode batch norm + activation equals BN then ReLU/Mish: outputs, gradients,
running statistics; and it keeps fewer tensors for the backward."""

from __future__ import annotations

import copy

import pytest
import torch
import torch.nn.functional as F

from ucfnet.models.layers import conv_bn_act, conv_bn_act_3d


def _unfused(block: torch.nn.Module, x: torch.Tensor) -> torch.Tensor:
    conv_norm, activation = block[0], block[1]
    z = conv_norm.norm(conv_norm.conv(x))
    return F.relu(z) if activation.kind == "relu" else F.mish(z)


@pytest.mark.parametrize("kind", ["relu", "mish"])
@pytest.mark.parametrize("dims", [2, 3])
def test_fused_norm_activation_matches_unfused(kind: str, dims: int) -> None:
    torch.manual_seed(0)
    block = (conv_bn_act if dims == 2 else conv_bn_act_3d)(3, 5)
    block[1].kind = kind
    torch.nn.init.uniform_(block[0].norm.weight, 0.5, 1.5)
    torch.nn.init.uniform_(block[0].norm.bias, -1.0, 1.0)
    reference = copy.deepcopy(block)
    shape = (2, 3, 6, 7) if dims == 2 else (2, 3, 4, 6, 7)
    memory_format = torch.channels_last if dims == 2 else torch.channels_last_3d
    x = (torch.randn(shape) * 3.0).contiguous(memory_format=memory_format).requires_grad_()
    for _ in range(2):  # the second step checks the running-statistics update again
        ours, theirs = block(x), _unfused(reference, x)
        torch.testing.assert_close(ours, theirs)
        grad = torch.randn_like(ours)
        params = [block[0].conv.weight, block[0].norm.weight, block[0].norm.bias]
        ref_params = [reference[0].conv.weight, reference[0].norm.weight, reference[0].norm.bias]
        torch.testing.assert_close(torch.autograd.grad((ours * grad).sum(), [x, *params]),
                                   torch.autograd.grad((theirs * grad).sum(), [x, *ref_params]),
                                   rtol=1e-5, atol=1e-4)
    for name in ("running_mean", "running_var", "num_batches_tracked"):
        torch.testing.assert_close(getattr(block[0].norm, name), getattr(reference[0].norm, name))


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
