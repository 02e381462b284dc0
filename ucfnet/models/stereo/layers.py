"""Building blocks shared by the UCFNet stereo network: a run-time switchable activation,
conv + batch-norm (+ activation) units in 2D and 3D, and channel scaling for ``width``."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from ucfnet.models.ops.conv3d import Conv3d, UpConv3d
from ucfnet.models.ops.norm_act import fusable, mish, mish_dense_, norm_activation
from ucfnet.models.ops.switch import fast_kernels_for

ACTIVATIONS = ("relu", "mish")


def scale(channels: int, width: float, minimum: int = 1) -> int:
    """``channels`` scaled by ``width`` and rounded; exact at ``width=1.0``, never below ``minimum``."""
    return max(minimum, round(channels * width))


class Activation(nn.Module):
    """ReLU or Mish, switchable at run time (the paper's "switch training": ReLU first, then Mish).

    Every activation of the network is one of these so that ``UCFNet.set_activation`` can flip
    them all at once without touching the weights. ``inplace`` is only used where the input is a
    fresh temporary (after a batch norm or a sum) that nothing else reads.
    """

    def __init__(self, kind: str = "mish", inplace: bool = True) -> None:
        super().__init__()
        self.kind = kind
        self.inplace = inplace

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.kind == "relu":
            return F.relu(x, inplace=self.inplace)
        if fast_kernels_for(x):
            if torch.is_grad_enabled() and x.requires_grad:
                return mish(x)
            if self.inplace:
                return mish_dense_(x)
        return F.mish(x, inplace=self.inplace)

    def extra_repr(self) -> str:
        return f"kind={self.kind}"


class ConvNorm(nn.Module):
    """A bias-free convolution followed by batch norm.

    In eval mode the norm (then an affine map with fixed statistics) is folded into the
    convolution's weights and bias on the fly: the same function in one pass instead of two,
    with no cached copy that could go stale. In training mode it is conv → BN, the BN computed by
    ``ucfnet.models.ops.norm_act`` (the same function as ``nn.BatchNorm*``).
    """

    def __init__(self, conv: nn.Conv2d | nn.Conv3d | nn.ConvTranspose3d, norm: nn.BatchNorm2d | nn.BatchNorm3d):
        super().__init__()
        self.conv = conv
        self.norm = norm

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.norm.training and torch.is_grad_enabled() and fusable(self.norm):
            y = self.conv(x)
            return norm_activation(y, self.norm, "identity") if fast_kernels_for(y) else self.norm(y)
        if self.training or self.norm.running_var is None or not fast_kernels_for(x):
            return self.norm(self.conv(x))
        scale = self.norm.weight * torch.rsqrt(self.norm.running_var + self.norm.eps)
        bias = self.norm.bias - self.norm.running_mean * scale
        # Output channels are dim 0 of a convolution's weight, dim 1 of a transposed one's.
        out_dim = 1 if isinstance(self.conv, nn.ConvTranspose3d) else 0
        shape = [1] * self.conv.weight.dim()
        shape[out_dim] = -1
        return self.conv._conv_forward(x, self.conv.weight * scale.view(shape), bias)


def conv_bn(in_channels: int, out_channels: int, kernel: int = 3, stride: int = 1) -> ConvNorm:
    """2D convolution (no bias, "same" padding) followed by batch norm."""
    conv = nn.Conv2d(in_channels, out_channels, kernel, stride, kernel // 2, bias=False)
    return ConvNorm(conv, nn.BatchNorm2d(out_channels))


class ConvNormAct(nn.Sequential):
    """``ConvNorm`` then the switchable ``Activation`` (a Sequential, so parameter names stay
    ``0.conv``, ``0.norm``). In training the norm and activation run as one autograd node that
    keeps one volume fewer for the backward (``ucfnet.models.ops.norm_act``)."""

    def __init__(self, conv_norm: ConvNorm, activation: Activation) -> None:
        super().__init__(conv_norm, activation)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        conv_norm, activation = self[0], self[1]
        if conv_norm.norm.training and torch.is_grad_enabled() and fusable(conv_norm.norm):
            y = conv_norm.conv(x)
            if fast_kernels_for(y):
                return norm_activation(y, conv_norm.norm, activation.kind)
            return activation(conv_norm.norm(y))
        return activation(conv_norm(x))


def conv_bn_act(in_channels: int, out_channels: int, kernel: int = 3, stride: int = 1) -> ConvNormAct:
    """2D convolution, batch norm and the switchable activation."""
    return ConvNormAct(conv_bn(in_channels, out_channels, kernel, stride), Activation())


def conv_bn_3d(in_channels: int, out_channels: int, kernel: int = 3, stride: int = 1) -> ConvNorm:
    """3D convolution over (disparity, height, width) followed by batch norm."""
    conv = Conv3d(in_channels, out_channels, kernel, stride, kernel // 2, bias=False)
    return ConvNorm(conv, nn.BatchNorm3d(out_channels))


def conv_bn_act_3d(in_channels: int, out_channels: int, kernel: int = 3, stride: int = 1) -> ConvNormAct:
    """3D convolution, batch norm and the switchable activation."""
    return ConvNormAct(conv_bn_3d(in_channels, out_channels, kernel, stride), Activation())


def deconv_bn_3d(in_channels: int, out_channels: int) -> ConvNorm:
    """Stride-2 3D transposed convolution (doubles D, H and W exactly) followed by batch norm."""
    return ConvNorm(UpConv3d(in_channels, out_channels), nn.BatchNorm3d(out_channels))


class ResidualBlock(nn.Module):
    """Two 3×3 conv-BN layers with an identity (or 1×1 projection) shortcut; activation inside only,
    as in the PSMNet/GwcNet feature extractors the paper builds on."""

    def __init__(self, in_channels: int, out_channels: int, stride: int = 1) -> None:
        super().__init__()
        self.conv1 = conv_bn_act(in_channels, out_channels, 3, stride)
        self.conv2 = conv_bn(out_channels, out_channels, 3, 1)
        self.shortcut: nn.Module = nn.Identity()
        if stride != 1 or in_channels != out_channels:
            self.shortcut = conv_bn(in_channels, out_channels, 1, stride)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.conv2(self.conv1(x)).add_(self.shortcut(x))


def init_weights(module: nn.Module) -> None:
    """He-normal (fan-out) convolutions, unit/zero batch norms: the usual init of 3D stereo networks."""
    for m in module.modules():
        if isinstance(m, (nn.Conv2d, nn.Conv3d, nn.ConvTranspose3d)):
            nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
            if m.bias is not None:
                nn.init.zeros_(m.bias)
        elif isinstance(m, (nn.BatchNorm2d, nn.BatchNorm3d)):
            nn.init.ones_(m.weight)
            nn.init.zeros_(m.bias)
