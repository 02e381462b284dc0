"""Building blocks shared by the UCFNet stereo network: a run-time switchable activation,
conv + batch-norm (+ activation) units in 2D and 3D, and channel scaling for ``width``."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

ACTIVATIONS = ("relu", "mish")


def scale(channels: int, width: float, minimum: int = 1) -> int:
    """``channels`` scaled by ``width`` and rounded; exact at ``width=1.0``, never below ``minimum``."""
    return max(minimum, int(round(channels * width)))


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
        if self.kind == "mish":
            return F.mish(x, inplace=self.inplace)
        return F.relu(x, inplace=self.inplace)

    def extra_repr(self) -> str:
        return f"kind={self.kind}"


def conv_bn(in_channels: int, out_channels: int, kernel: int = 3, stride: int = 1, dilation: int = 1) -> nn.Sequential:
    """2D convolution (no bias, "same" padding) followed by batch norm."""
    padding = dilation * (kernel // 2)
    return nn.Sequential(
        nn.Conv2d(in_channels, out_channels, kernel, stride, padding, dilation=dilation, bias=False),
        nn.BatchNorm2d(out_channels),
    )


def conv_bn_act(in_channels: int, out_channels: int, kernel: int = 3, stride: int = 1) -> nn.Sequential:
    """2D convolution, batch norm and the switchable activation."""
    return nn.Sequential(*conv_bn(in_channels, out_channels, kernel, stride), Activation())


def conv_bn_3d(in_channels: int, out_channels: int, kernel: int = 3, stride: int = 1) -> nn.Sequential:
    """3D convolution over (disparity, height, width) followed by batch norm."""
    return nn.Sequential(
        nn.Conv3d(in_channels, out_channels, kernel, stride, kernel // 2, bias=False),
        nn.BatchNorm3d(out_channels),
    )


def conv_bn_act_3d(in_channels: int, out_channels: int, kernel: int = 3, stride: int = 1) -> nn.Sequential:
    """3D convolution, batch norm and the switchable activation."""
    return nn.Sequential(*conv_bn_3d(in_channels, out_channels, kernel, stride), Activation())


def deconv_bn_3d(in_channels: int, out_channels: int) -> nn.Sequential:
    """Stride-2 3D transposed convolution (doubles D, H and W exactly) followed by batch norm."""
    return nn.Sequential(
        nn.ConvTranspose3d(in_channels, out_channels, 3, stride=2, padding=1, output_padding=1, bias=False),
        nn.BatchNorm3d(out_channels),
    )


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
