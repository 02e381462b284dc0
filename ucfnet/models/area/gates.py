"""Gate units of the area-level uncertainty network: G^i = [G_m^i, G_r^i] = AvgPool(S(δ(x))).

δ maps the concatenated fusion block and decoder (or Fold-ASPP) features to two channels; the
sigmoid and global average pooling turn them into two scalars per image in (0, 1), one weighting
the main decoder branch and one the residual decoder branch at that scale.
"""

from __future__ import annotations

import torch
from torch import nn

from ucfnet.models.conv_blocks import conv_bn_relu


class GateUnit(nn.Module):
    """Two 3×3 convolutions to 2 channels, sigmoid, global average pooling → (B, 2, 1, 1)."""

    def __init__(self, in_channels: int, hidden_channels: int) -> None:
        super().__init__()
        self.conv = nn.Sequential(
            conv_bn_relu(in_channels, hidden_channels), nn.Conv2d(hidden_channels, 2, 3, padding=1)
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.sigmoid(self.conv(x)).mean(dim=(2, 3), keepdim=True)
