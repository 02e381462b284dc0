"""Decoder units of the area-level and monocular networks: conv + BN + ReLU, bilinear resize.

ReLU rather than the stereo net's switchable Mish, matching the ResNet-34 encoders these decoders
sit on; dilation is needed by Fold-ASPP.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn


def conv_bn_relu(in_channels: int, out_channels: int, kernel: int = 3, dilation: int = 1) -> nn.Sequential:
    """Convolution ("same" padding, no bias), batch norm, ReLU."""
    padding = dilation * (kernel // 2)
    return nn.Sequential(
        nn.Conv2d(in_channels, out_channels, kernel, 1, padding, dilation, bias=False),
        nn.BatchNorm2d(out_channels),
        nn.ReLU(inplace=True),
    )


def resize_bilinear(x: torch.Tensor, size: torch.Size | tuple[int, int]) -> torch.Tensor:
    """Bilinear resize of a (B,C,H,W) map to ``size`` (the paper's Up(·))."""
    return F.interpolate(x, size=tuple(size), mode="bilinear", align_corners=False)
