"""Batch norm and activation as one autograd node for training (the same function as
``BatchNorm`` then ``ReLU``/``Mish``).

Unfused, a conv → BN → Mish layer keeps three volumes for its backward: the convolution's output
(for BN), the normalised volume (for Mish) and Mish's output (for the next layer). The fused node
keeps only the convolution's output and the per-channel statistics and recomputes the normalised
volume in its backward, a cheap affine map: one volume fewer per layer, which on the paper-size
network is most of a gigabyte. Running statistics are updated exactly as ``nn.BatchNorm*`` does.

Mish and its derivative are computed from one exponential: with e = exp(z) and n = e (e + 2),
tanh(softplus(z)) = n / (n + 2) and d mish / dz = (n + 4 z e (e + 1) / (n + 2)) / (n + 2).
z is clamped at 20 inside the exponential only, where n / (n + 2) is already 1 in float32.
"""

from __future__ import annotations

import torch
from torch import nn
from torch.autograd.function import FunctionCtx, once_differentiable

EXP_CLAMP = 20.0


def _mish_ratio(z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(e, n, 1 / (n + 2)) for e = exp(min(z, 20)), n = e (e + 2)."""
    e = torch.exp(z.clamp(max=EXP_CLAMP))
    n = (e + 2.0).mul_(e)
    return e, n, (n + 2.0).reciprocal_()


def _channel_view(values: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
    return values.view(1, -1, *([1] * (like.dim() - 2)))


class _NormActivation(torch.autograd.Function):
    @staticmethod
    def forward(ctx: FunctionCtx, x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor,
                running_mean: torch.Tensor, running_var: torch.Tensor, momentum: float, eps: float,
                kind: str) -> torch.Tensor:
        out, mean, invstd = torch.native_batch_norm(x, weight, bias, running_mean, running_var, True, momentum, eps)
        if kind == "relu":
            out.clamp_(min=0.0)
            ctx.save_for_backward(x, weight, bias, mean, invstd, out)
        else:
            _, n, inverse = _mish_ratio(out)
            out.mul_(n.mul_(inverse))
            ctx.save_for_backward(x, weight, bias, mean, invstd)
        ctx.kind, ctx.eps = kind, eps
        return out

    @staticmethod
    @once_differentiable
    def backward(ctx: FunctionCtx, grad: torch.Tensor) -> tuple[torch.Tensor | None, ...]:
        x, weight, bias, mean, invstd, *relu_out = ctx.saved_tensors
        memory_format = torch.channels_last_3d if x.dim() == 5 else torch.channels_last
        if not x.is_contiguous(memory_format=memory_format):
            memory_format = torch.contiguous_format
        grad = grad.contiguous(memory_format=memory_format)
        if ctx.kind == "relu":
            grad_norm = grad * (relu_out[0] > 0)
        else:
            scale = invstd * weight
            z = torch.addcmul(_channel_view(bias - mean * scale, x), x, _channel_view(scale, x))
            e, n, inverse = _mish_ratio(z)
            derivative = (e + 1.0).mul_(e).mul_(z).mul_(inverse).mul_(4.0).add_(n).mul_(inverse)
            grad_norm = derivative.mul_(grad)
        grad_x, grad_weight, grad_bias = torch.ops.aten.native_batch_norm_backward(
            grad_norm, x, weight, None, None, mean, invstd, True, ctx.eps, list(ctx.needs_input_grad[:3]))
        return grad_x, grad_weight, grad_bias, None, None, None, None, None


FUSABLE_NORMS = (nn.BatchNorm2d, nn.BatchNorm3d)


def fusable(norm: nn.Module) -> bool:
    """Whether ``norm`` is a plain affine batch norm with running statistics (not SyncBatchNorm)."""
    return type(norm) in FUSABLE_NORMS and norm.affine and norm.track_running_stats


def norm_activation(x: torch.Tensor, norm: nn.BatchNorm2d | nn.BatchNorm3d, kind: str) -> torch.Tensor:
    """Training-mode ``activation(norm(x))`` as one node (``kind`` "relu" or "mish"); updates the
    running statistics and ``num_batches_tracked`` as ``norm`` would."""
    norm.num_batches_tracked.add_(1)
    momentum = 1.0 / float(norm.num_batches_tracked) if norm.momentum is None else norm.momentum
    return _NormActivation.apply(x, norm.weight, norm.bias, norm.running_mean, norm.running_var, momentum,
                                 norm.eps, kind)
