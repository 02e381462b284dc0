"""Batch norm and activation as one autograd node for training (the same function as
``BatchNorm`` then ``ReLU``/``Mish``, or the batch norm alone), and the Mish maths.

Unfused, a conv → BN → Mish layer keeps three volumes for its backward: the convolution's output
(for BN), the normalised volume (for Mish) and Mish's output (for the next layer). The fused node
keeps only the convolution's output and the per-channel statistics and recomputes the normalised
volume in its backward, a cheap affine map: one volume fewer per layer, which on the paper-size
network is most of a gigabyte. Running statistics are updated exactly as ``nn.BatchNorm*`` does.

Mish and its derivative are computed from one exponential: with e = exp(z) and n = e (e + 2),
tanh(softplus(z)) = n / (n + 2) and d mish / dz = (n + 4 z e (e + 1) / (n + 2)) / (n + 2).
z is clamped at 20 inside the exponential only, where n / (n + 2) is already 1 in float32.

On channels-last tensors (every volume and feature map of the stereo network) the node works on
a (rows, k·C) matrix view of the memory, k chosen so that a row spans 64 values (PyTorch's own
channels-last batch norm is 6–8× slower than that when C is 4–8, the default profile's width
0.25), and runs its dozen elementwise passes chunk by chunk, so that a chunk and its
temporaries stay in cache instead of streaming every full-size volume through memory a dozen
times.
"""

from __future__ import annotations

from collections.abc import Iterator

import torch
import torch.nn.functional as F
from torch import nn
from torch.autograd.function import FunctionCtx, once_differentiable

EXP_CLAMP = 20.0
ROW_VALUES = 64  # values per row of the matrix view: whole vector registers along a row
CHUNK_VALUES = 1 << 17  # values per chunk of the elementwise passes (512 KiB of float32)
KINDS = ("relu", "mish", "identity")


def mish_(z: torch.Tensor) -> torch.Tensor:
    """Mish in place: z · n / (n + 2). Not differentiable (used where autograd is not recording)."""
    e = torch.exp(z.clamp(max=EXP_CLAMP))
    n = (e + 2.0).mul_(e)
    return z.mul_(n.div_(n + 2.0))


def mish_derivative(z: torch.Tensor) -> torch.Tensor:
    """d mish / dz, a new tensor."""
    e = torch.exp(z.clamp(max=EXP_CLAMP))
    n = (e + 2.0).mul_(e)
    inverse = (n + 2.0).reciprocal_()
    return (e + 1.0).mul_(e).mul_(z).mul_(inverse).mul_(4.0).add_(n).mul_(inverse)


def _dense_format(x: torch.Tensor) -> torch.memory_format | None:
    """The memory format in which ``x`` is dense (contiguous or channels-last), or None."""
    if x.is_contiguous():
        return torch.contiguous_format
    if x.dim() in (4, 5) and x.is_contiguous(memory_format=_channels_last_format(x)):
        return _channels_last_format(x)
    return None


def flat_view(x: torch.Tensor) -> torch.Tensor | None:
    """A 1-D view over all of ``x``'s elements when its memory is dense (contiguous or channels-last)."""
    memory_format = _dense_format(x)
    if memory_format is None:
        return None
    if memory_format is torch.contiguous_format:
        return x.view(-1)
    return x.permute(0, *range(2, x.dim()), 1).view(-1)


def _flat_chunks(flat: torch.Tensor) -> Iterator[slice]:
    for start in range(0, flat.numel(), CHUNK_VALUES):
        yield slice(start, start + CHUNK_VALUES)


def mish_dense_(x: torch.Tensor) -> torch.Tensor:
    """In-place Mish (``mish_``) chunk by chunk over ``x``'s memory, so that each chunk's few
    elementwise passes run in cache; ``F.mish`` in place when ``x`` is not dense. About 3× faster
    than ``F.mish`` (whose ``log1p`` is slow). Not differentiable."""
    flat = flat_view(x)
    if flat is None:
        return F.mish(x, inplace=True)
    for part in _flat_chunks(flat):
        mish_(flat[part])
    return x


class _Mish(torch.autograd.Function):
    """Mish as one autograd node, forward and backward from one exponential each, chunk by chunk.
    PyTorch's CPU ``mish`` / ``mish_backward`` evaluate exp, log1p and tanh (and a sigmoid) per
    element, about 3× slower here."""

    @staticmethod
    def forward(ctx: FunctionCtx, x: torch.Tensor) -> torch.Tensor:
        ctx.save_for_backward(x)
        return mish_dense_(x.clone(memory_format=torch.preserve_format))

    @staticmethod
    @once_differentiable
    def backward(ctx: FunctionCtx, grad: torch.Tensor) -> torch.Tensor:
        (x,) = ctx.saved_tensors
        grad = grad.contiguous(memory_format=_dense_format(x))
        grad_x = torch.empty_like(x)
        source, upstream, target = flat_view(x), flat_view(grad), flat_view(grad_x)
        for part in _flat_chunks(source):
            torch.mul(mish_derivative(source[part]), upstream[part], out=target[part])
        return grad_x


def mish(x: torch.Tensor) -> torch.Tensor:
    """Differentiable Mish (the same function as ``F.mish``) on a dense tensor; ``F.mish`` otherwise."""
    if _dense_format(x) is None:
        return F.mish(x)
    return _Mish.apply(x)


def _activate_(z: torch.Tensor, kind: str) -> torch.Tensor:
    if kind == "relu":
        return z.clamp_(min=0.0)
    return mish_(z) if kind == "mish" else z


def _derivative(z: torch.Tensor, kind: str) -> torch.Tensor:
    return z > 0 if kind == "relu" else mish_derivative(z)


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
    return flat_view(x).view(-1, k * channels), k


def _chunks(rows: torch.Tensor) -> Iterator[slice]:
    step = max(1, CHUNK_VALUES // rows.shape[1])
    for start in range(0, rows.shape[0], step):
        yield slice(start, start + step)


def _per_channel(sums: torch.Tensor, k: int) -> torch.Tensor:
    """(k·C) column sums → (C) channel sums."""
    return sums.view(k, -1).sum(0)


def _channel_view(values: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
    return values.view(1, -1, *([1] * (like.dim() - 2)))


def _affine(mean: torch.Tensor, invstd: torch.Tensor, weight: torch.Tensor,
            bias: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(scale, shift) per channel: norm(x) = x · scale + shift."""
    scale = invstd * weight
    return scale, bias - mean * scale


def _rows_forward(x: torch.Tensor, rows: torch.Tensor, k: int, weight: torch.Tensor, bias: torch.Tensor,
                  running_mean: torch.Tensor, running_var: torch.Tensor, momentum: float, eps: float,
                  kind: str) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """activation(batch norm(x)) through the matrix view: (out, mean, invstd); the running
    statistics updated (the variance unbiased, as nn.BatchNorm does)."""
    count = rows.shape[0] * k
    mean = _per_channel(rows.sum(0), k) / count
    tiled_mean = mean.repeat(k)
    squares = torch.zeros_like(tiled_mean)
    for part in _chunks(rows):
        squares += (rows[part] - tiled_mean).square_().sum(0)
    var = _per_channel(squares, k) / count
    invstd = (var + eps).rsqrt()
    scale, shift = (v.repeat(k) for v in _affine(mean, invstd, weight, bias))
    out = torch.empty_like(x)
    out_rows, _ = _rows(out)
    for part in _chunks(rows):
        _activate_(torch.addcmul(shift, rows[part], scale, out=out_rows[part]), kind)
    running_mean.mul_(1.0 - momentum).add_(mean, alpha=momentum)
    running_var.mul_(1.0 - momentum).add_(var * (count / max(count - 1, 1)), alpha=momentum)
    return out, mean, invstd


def _rows_backward(grad: torch.Tensor, x: torch.Tensor, rows: torch.Tensor, k: int, weight: torch.Tensor,
                   bias: torch.Tensor, mean: torch.Tensor, invstd: torch.Tensor,
                   kind: str) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(grad_x, grad_weight, grad_bias) through the matrix view, both tensors channels-last.
    With g the gradient at the norm's output, grad_x = a·g + b·x + c per channel."""
    grad_rows, _ = _rows(grad)
    count = rows.shape[0] * k
    scale, shift = (v.repeat(k) for v in _affine(mean, invstd, weight, bias))
    grad_norm = grad_rows if kind == "identity" else torch.empty_like(grad_rows)
    sum_grad, sum_grad_x = torch.zeros_like(scale), torch.zeros_like(scale)
    for part in _chunks(rows):
        g = grad_rows[part]
        if kind != "identity":
            g = torch.mul(g, _derivative(torch.addcmul(shift, rows[part], scale), kind), out=grad_norm[part])
        sum_grad += g.sum(0)
        sum_grad_x += (g * rows[part]).sum(0)
    grad_bias = _per_channel(sum_grad, k)
    grad_weight = (_per_channel(sum_grad_x, k) - mean * grad_bias) * invstd  # Σ g · x̂
    a = invstd * weight
    b = -a * invstd * grad_weight / count
    c = -a * grad_bias / count - b * mean
    a, b, c = a.repeat(k), b.repeat(k), c.repeat(k)
    grad_x = torch.empty_like(x)
    grad_x_rows, _ = _rows(grad_x)
    for part in _chunks(rows):
        torch.addcmul(c, rows[part], b, out=grad_x_rows[part]).addcmul_(grad_norm[part], a)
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
            _activate_(out, kind)
        else:
            out, mean, invstd = _rows_forward(x, *rows, weight, bias, running_mean, running_var, momentum, eps, kind)
        ctx.save_for_backward(x, weight, bias, mean, invstd)
        ctx.kind, ctx.eps = kind, eps
        return out

    @staticmethod
    @once_differentiable
    def backward(ctx: FunctionCtx, grad: torch.Tensor) -> tuple[torch.Tensor | None, ...]:
        x, weight, bias, mean, invstd = ctx.saved_tensors
        rows = _rows(x)
        if rows is not None:
            grad = grad.contiguous(memory_format=_channels_last_format(x))
            grad_x, grad_weight, grad_bias = _rows_backward(grad, x, *rows, weight, bias, mean, invstd, ctx.kind)
        else:
            grad = grad.contiguous()
            if ctx.kind != "identity":
                scale, shift = _affine(mean, invstd, weight, bias)
                z = torch.addcmul(_channel_view(shift, x), x, _channel_view(scale, x))
                grad = grad * _derivative(z, ctx.kind)
            grad_x, grad_weight, grad_bias = torch.ops.aten.native_batch_norm_backward(
                grad, x, weight, None, None, mean, invstd, True, ctx.eps, list(ctx.needs_input_grad[:3]))
        return grad_x, grad_weight, grad_bias, None, None, None, None, None


FUSABLE_NORMS = (nn.BatchNorm2d, nn.BatchNorm3d)


def fusable(norm: nn.Module) -> bool:
    """Whether ``norm`` is a plain affine batch norm with running statistics (not SyncBatchNorm)."""
    return type(norm) in FUSABLE_NORMS and norm.affine and norm.track_running_stats


def norm_activation(x: torch.Tensor, norm: nn.BatchNorm2d | nn.BatchNorm3d, kind: str) -> torch.Tensor:
    """Training-mode ``activation(norm(x))`` as one node (``kind`` "relu", "mish" or "identity");
    updates the running statistics and ``num_batches_tracked`` as ``norm`` would."""
    if kind not in KINDS:
        raise ValueError(f"activation must be one of {KINDS}, got {kind!r}")
    norm.num_batches_tracked.add_(1)
    momentum = 1.0 / float(norm.num_batches_tracked) if norm.momentum is None else norm.momentum
    return _NormActivation.apply(x, norm.weight, norm.bias, norm.running_mean, norm.running_var, momentum,
                                 norm.eps, kind)
