"""CPU kernels for the 3D convolutions of the cost aggregation.

The convolutions computed are exactly PyTorch's (same weights, same taps); only the kernel that
computes them differs. On CPU, PyTorch's backend choice sends a batch-1 float volume with
N·C·D·H ≤ 20480 (the 1/16 and 1/32 volumes, every hourglass bottleneck, the sub-pixel parts of
the transposed convolutions) to its unvectorised ``slow_conv3d``, forward and backward, several
times slower than oneDNN. The forward can call oneDNN directly; the backward picks its kernel
with the same rule, so when a gradient is needed such a volume is convolved as a batch of two
width halves (each with the columns its kernel reads), which the rule sends to oneDNN.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from ucfnet.models.ops.switch import fast_kernels_for

Triple = tuple[int, int, int]

# PyTorch's threshold on N·C·D·H below which a batch-1 3D convolution takes slow_conv3d.
SLOW_KERNEL_LIMIT = 20480


def onednn_ready(x: torch.Tensor) -> bool:
    """Whether ``x`` goes to oneDNN's convolution: the fast kernels apply to it (``switch``)."""
    return fast_kernels_for(x)


def _records_grad(x: torch.Tensor, weight: torch.Tensor) -> bool:
    """Whether autograd will differentiate a convolution of ``x`` with ``weight``."""
    return torch.is_grad_enabled() and (x.requires_grad or weight.requires_grad)


def _backward_takes_slow_kernel(x: torch.Tensor, weight: torch.Tensor, groups: int) -> bool:
    batch, channels, depth, height = x.shape[:4]
    small = batch * channels * depth * height <= SLOW_KERNEL_LIMIT
    return _records_grad(x, weight) and groups == 1 and batch == 1 and small


def _width_halves_conv(x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor | None, stride: Triple,
                       padding: Triple) -> torch.Tensor:
    """The batch-1 convolution of ``x`` computed as a batch of two: the left and right halves of
    the output width, each from the padded input columns it reads. For an odd output width the
    halves share the middle column, which is taken from the left half."""
    kernel_w, stride_w, pad_w = weight.shape[-1], stride[2], padding[2]
    out_w = (x.shape[-1] + 2 * pad_w - kernel_w) // stride_w + 1
    half = (out_w + 1) // 2
    span = (half - 1) * stride_w + kernel_w
    padded = F.pad(x, (pad_w, pad_w))
    second = (out_w - half) * stride_w
    pair = torch.cat((padded[..., :span], padded[..., second : second + span]), dim=0)
    out = torch.mkldnn_convolution(pair, weight, bias, (padding[0], padding[1], 0), stride, (1, 1, 1), 1)
    return torch.cat((out[:1], out[1:, ..., 2 * half - out_w :]), dim=-1)


def _pointwise(x: torch.Tensor, weight: torch.Tensor, stride: Triple, padding: Triple, groups: int) -> bool:
    """Whether the convolution is a 1×1×1, stride-1 channel mix of a channels-last volume."""
    return (weight.shape[2:] == (1, 1, 1) and stride == (1, 1, 1) and padding == (0, 0, 0) and groups == 1
            and x.is_contiguous(memory_format=torch.channels_last_3d))


def _pointwise_conv(x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor | None) -> torch.Tensor:
    """A 1×1×1 convolution of a channels-last volume as one matrix product over its (voxels, C)
    memory. oneDNN's backward returns this input gradient in the contiguous layout, and every
    channels-last consumer upstream then copies it back (seven such copies a pre-training step)."""
    out = F.linear(x.permute(0, 2, 3, 4, 1), weight.flatten(1), bias)
    return out.permute(0, 4, 1, 2, 3)


def conv3d(x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor | None, stride: Triple, padding: Triple,
           groups: int = 1) -> torch.Tensor:
    """``F.conv3d`` (zero padding, no dilation) on oneDNN wherever the input allows it."""
    if not onednn_ready(x):
        return F.conv3d(x, weight, bias, stride, padding, 1, groups)
    if _pointwise(x, weight, stride, padding, groups):
        return _pointwise_conv(x, weight, bias)
    if _backward_takes_slow_kernel(x, weight, groups) and x.shape[-1] + 2 * padding[2] > weight.shape[-1]:
        return _width_halves_conv(x, weight, bias, stride, padding)
    return torch.mkldnn_convolution(x, weight, bias, padding, stride, (1, 1, 1), groups)


class Conv3d(nn.Conv3d):
    """``nn.Conv3d`` computed by :func:`conv3d` (oneDNN on CPU, forward and backward)."""

    def _conv_forward(self, x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor | None) -> torch.Tensor:
        if self.padding_mode == "zeros" and self.dilation == (1, 1, 1) and isinstance(self.padding, tuple):
            return conv3d(x, weight, bias, self.stride, self.padding, self.groups)
        return super()._conv_forward(x, weight, bias)


def _parity_taps(weight: torch.Tensor, dim: int, parity: int) -> torch.Tensor:
    """Kernel taps of a stride-2, kernel-3, padding-1 transposed convolution that reach output
    parity ``parity`` along ``dim``, ordered by input offset: even outputs 2m read input m through
    tap 1; odd outputs 2m+1 read input m through tap 2 and input m+1 through tap 0."""
    if parity == 0:
        return weight.narrow(dim, 1, 1)
    return weight.flip(dim)[(slice(None),) * dim + (slice(None, None, 2),)]


def _sub_pixel_transposed(x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor | None) -> torch.Tensor:
    """``conv_transpose3d(x, weight, bias, stride=2, padding=1, output_padding=1)`` as eight
    stride-1 oneDNN convolutions, one per output parity: exactly the 27 taps, no zero-inserted
    input."""
    batch, _, depth, height, width = x.shape
    out_channels = weight.shape[1]
    padded = F.pad(x, (0, 1, 0, 1, 0, 1))
    # The output is written through its physical channels-last layout (B, D, 2, H, 2, W, 2, C):
    # each parity is then a plain block copy; assigning to out[:, :, pd::2, ph::2, pw::2]
    # directly is tens of times slower.
    out = x.new_empty(batch, depth, 2, height, 2, width, 2, out_channels)
    regular = weight.transpose(0, 1)  # (C_out, C_in, k, k, k): a regular convolution's layout
    for pd in (0, 1):
        taps_d = _parity_taps(regular, 2, pd)
        for ph in (0, 1):
            taps_dh = _parity_taps(taps_d, 3, ph)
            for pw in (0, 1):
                kernel = _parity_taps(taps_dh, 4, pw).contiguous()
                kd, kh, kw = kernel.shape[2:]
                source = padded[:, :, : depth + kd - 1, : height + kh - 1, : width + kw - 1]
                part = torch.mkldnn_convolution(source, kernel, bias, (0, 0, 0), (1, 1, 1), (1, 1, 1), 1)
                out[:, :, pd, :, ph, :, pw] = part.permute(0, 2, 3, 4, 1)
    return out.view(batch, 2 * depth, 2 * height, 2 * width, out_channels).permute(0, 4, 1, 2, 3)


class _TransposedConv3d(torch.autograd.Function):
    """The stride-2 transposed convolution with a backward of its own.

    A transposed convolution is the adjoint of the strided convolution with the same weight, so
    its input gradient is that convolution of the output gradient, and its weight gradient is
    that convolution's weight gradient with the input as output gradient: one oneDNN
    convolution and one weight gradient, instead of eight sliced parts and their copies.
    """

    @staticmethod
    def forward(ctx: torch.autograd.function.FunctionCtx, x: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
        ctx.save_for_backward(x, weight)
        return _sub_pixel_transposed(x, weight, None)

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx: torch.autograd.function.FunctionCtx,
                 grad: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | None]:
        x, weight = ctx.saved_tensors
        grad = grad.contiguous(memory_format=torch.channels_last_3d)
        if not ctx.needs_input_grad[1]:
            return conv3d(grad, weight, None, (2, 2, 2), (1, 1, 1)), None
        with torch.enable_grad():
            leaf = weight.detach().requires_grad_()
            grad_x = conv3d(grad, leaf, None, (2, 2, 2), (1, 1, 1))
            (grad_weight,) = torch.autograd.grad(grad_x, leaf, x)
        return grad_x.detach(), grad_weight


class UpConv3d(nn.ConvTranspose3d):
    """``ConvTranspose3d(k=3, stride=2, padding=1, output_padding=1)``, same parameters, computed on
    CPU by sub-pixel decomposition (eight stride-1 convolutions, one per output parity), with a
    backward from the adjoint strided convolution. PyTorch has no fast CPU kernel for 3D
    transposed convolutions.
    """

    def __init__(self, in_channels: int, out_channels: int) -> None:
        super().__init__(in_channels, out_channels, 3, stride=2, padding=1, output_padding=1, bias=False)

    def forward(self, x: torch.Tensor, output_size: list[int] | None = None) -> torch.Tensor:
        if output_size is not None:
            return super().forward(x, output_size)
        return self._conv_forward(x, self.weight, self.bias)

    def _conv_forward(self, x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor | None) -> torch.Tensor:
        """The transposed convolution with explicit weights (lets ``ConvNorm`` fold a batch norm in)."""
        if not onednn_ready(x):
            return F.conv_transpose3d(x, weight, bias, self.stride, self.padding, self.output_padding)
        if not _records_grad(x, weight):
            return _sub_pixel_transposed(x, weight, bias)
        out = _TransposedConv3d.apply(x, weight)
        return out if bias is None else out + bias.view(1, -1, 1, 1, 1)
