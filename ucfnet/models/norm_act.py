"""Batch norm and activation as one autograd node for training (the same function as
``BatchNorm`` then ``ReLU``/``Mish``, or the batch norm alone).

Unfused, a conv → BN → Mish layer keeps three volumes for its backward: the convolution's output
(for BN), the normalised volume (for Mish) and Mish's output (for the next layer). The fused node
keeps only the convolution's output and the per-channel statistics and recomputes the normalised
volume in its backward, a cheap affine map: one volume fewer per layer, which on the paper-size
network is most of a gigabyte. Running statistics are updated exactly as ``nn.BatchNorm*`` does.

Mish and its derivative are computed from one exponential: with e = exp(z) and n = e (e + 2),
tanh(softplus(z)) = n / (n + 2) and d mish / dz = (n + 4 z e (e + 1) / (n + 2)) / (n + 2).
z is clamped at 20 inside the exponential only, where n / (n + 2) is already 1 in float32.

On channels-last tensors (every volume and feature map of the stereo network) the statistics and
the affine maps run on a (rows, k·C) matrix view of the memory, k chosen so that a row spans 64
values: PyTorch's own channels-last batch norm is 6–8× slower than that when C is 4–8 (the
default profile's width 0.25).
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


ROW_VALUES = 64  # values per row of the matrix view: whole vector registers along a row


def _channels_last_format(x: torch.Tensor) -> torch.memory_format:
    return torch.channels_last_3d if x.dim() == 5 else torch.channels_last


def _rows(x: torch.Tensor) -> tuple[torch.Tensor, int] | None:
    """A (rows, k·C) view of a channels-last ``x`` (column j holds channel j mod C) and k, or None
    when ``x`` is not channels-last in memory."""
    if x.dim() not in (4, 5) or not x.is_contiguous(memory_format=_channels_last_format(x)) or x.numel() == 0:
        return None
    channels = x.shape[1]
    pixels = x.numel() // channels
    k = 1
    while k * channels < ROW_VALUES and pixels % (2 * k) == 0:
        k *= 2
    return x.permute(0, *range(2, x.dim()), 1).reshape(-1, k * channels), k


def _column_sums(rows: torch.Tensor, k: int) -> torch.Tensor:
    return rows.sum(0).view(k, -1).sum(0)


def _rows_batch_norm(x: torch.Tensor, rows: torch.Tensor, k: int, weight: torch.Tensor, bias: torch.Tensor,
                     running_mean: torch.Tensor, running_var: torch.Tensor, momentum: float,
                     eps: float) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Training-mode batch norm of channels-last ``x`` through its matrix view: (out, mean, invstd),
    the running statistics updated (the variance unbiased, as nn.BatchNorm does)."""
    count = rows.shape[0] * k
    mean = _column_sums(rows, k) / count
    var = _column_sums((rows - mean.repeat(k)).square_(), k) / count
    invstd = (var + eps).rsqrt()
    scale = invstd * weight
    out = torch.empty_like(x)
    out_rows, _ = _rows(out)
    torch.addcmul((bias - mean * scale).repeat(k), rows, scale.repeat(k), out=out_rows)
    with torch.no_grad():
        running_mean.mul_(1.0 - momentum).add_(mean, alpha=momentum)
        running_var.mul_(1.0 - momentum).add_(var * (count / max(count - 1, 1)), alpha=momentum)
    return out, mean, invstd


def _rows_batch_norm_backward(grad: torch.Tensor, x: torch.Tensor, weight: torch.Tensor, mean: torch.Tensor,
                              invstd: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(grad_x, grad_weight, grad_bias) of the training-mode batch norm, both tensors channels-last:
    grad_x = a·grad + b·x + c per channel."""
    (rows, k), (grad_rows, _) = _rows(x), _rows(grad.contiguous(memory_format=_channels_last_format(x)))
    count = rows.shape[0] * k
    grad_bias = _column_sums(grad_rows, k)
    grad_weight = (_column_sums(grad_rows * rows, k) - mean * grad_bias) * invstd  # Σ grad · x̂
    a = invstd * weight
    b = -a * invstd * grad_weight / count
    c = -a * grad_bias / count - b * mean
    grad_x = torch.empty_like(x)
    grad_x_rows, _ = _rows(grad_x)
    torch.addcmul(c.repeat(k), rows, b.repeat(k), out=grad_x_rows).addcmul_(grad_rows, a.repeat(k))
    return grad_x, grad_weight, grad_bias


class _NormActivation(torch.autograd.Function):
    @staticmethod
    def forward(ctx: FunctionCtx, x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor,
                running_mean: torch.Tensor, running_var: torch.Tensor, momentum: float, eps: float,
                kind: str) -> torch.Tensor:
        rows = _rows(x)
        if rows is None:
            out, mean, invstd = torch.native_batch_norm(x, weight, bias, running_mean, running_var, True, momentum,
                                                        eps)
        else:
            out, mean, invstd = _rows_batch_norm(x, *rows, weight, bias, running_mean, running_var, momentum, eps)
        if kind == "identity":
            ctx.save_for_backward(x, weight, bias, mean, invstd)
        elif kind == "relu":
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
        on_rows = _rows(x) is not None
        grad = grad.contiguous(memory_format=_channels_last_format(x) if on_rows else torch.contiguous_format)
        if ctx.kind == "identity":
            grad_norm = grad
        elif ctx.kind == "relu":
            grad_norm = grad * (relu_out[0] > 0)
        else:
            scale = invstd * weight
            z = torch.addcmul(_channel_view(bias - mean * scale, x), x, _channel_view(scale, x))
            e, n, inverse = _mish_ratio(z)
            derivative = (e + 1.0).mul_(e).mul_(z).mul_(inverse).mul_(4.0).add_(n).mul_(inverse)
            grad_norm = derivative.mul_(grad)
        if on_rows:
            grad_x, grad_weight, grad_bias = _rows_batch_norm_backward(grad_norm, x, weight, mean, invstd)
        else:
            grad_x, grad_weight, grad_bias = torch.ops.aten.native_batch_norm_backward(
                grad_norm, x, weight, None, None, mean, invstd, True, ctx.eps, list(ctx.needs_input_grad[:3]))
        return grad_x, grad_weight, grad_bias, None, None, None, None, None


FUSABLE_NORMS = (nn.BatchNorm2d, nn.BatchNorm3d)


def fusable(norm: nn.Module) -> bool:
    """Whether ``norm`` is a plain affine batch norm with running statistics (not SyncBatchNorm)."""
    return type(norm) in FUSABLE_NORMS and norm.affine and norm.track_running_stats


def norm_activation(x: torch.Tensor, norm: nn.BatchNorm2d | nn.BatchNorm3d, kind: str) -> torch.Tensor:
    """Training-mode ``activation(norm(x))`` as one node (``kind`` "relu", "mish" or "identity"); updates the
    running statistics and ``num_batches_tracked`` as ``norm`` would."""
    norm.num_batches_tracked.add_(1)
    momentum = 1.0 / float(norm.num_batches_tracked) if norm.momentum is None else norm.momentum
    return _NormActivation.apply(x, norm.weight, norm.bias, norm.running_mean, norm.running_var, momentum,
                                 norm.eps, kind)
