"""ResNet-34 encoder written in-house (no torchvision): the final pooling and fully connected
layers are removed, and every stage's feature map is returned.

Used by the area-level uncertainty network (two encoders, E_l and E_U) and by the monocular
depth network. ``width`` scales every channel count (1.0 = the standard ResNet-34).
"""

from __future__ import annotations

import torch
from torch import nn

RESNET34_BLOCKS = (3, 4, 6, 3)
RESNET34_CHANNELS = (64, 128, 256, 512)


def scaled_channels(channels: int, width: float) -> int:
    """Channel count scaled by ``width``, at least 8 and a multiple of 8 (keeps group norms/GWC valid)."""
    return max(8, round(channels * width / 8.0) * 8)


class BasicBlock(nn.Module):
    """The two-conv residual block of ResNet-18/34."""

    def __init__(self, in_channels: int, out_channels: int, stride: int = 1) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(in_channels, out_channels, 3, stride, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(out_channels)
        self.conv2 = nn.Conv2d(out_channels, out_channels, 3, 1, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(out_channels)
        self.relu = nn.ReLU(inplace=True)
        self.downsample: nn.Module | None = None
        if stride != 1 or in_channels != out_channels:
            self.downsample = nn.Sequential(
                nn.Conv2d(in_channels, out_channels, 1, stride, bias=False), nn.BatchNorm2d(out_channels)
            )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        identity = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.bn2(self.conv2(out))
        return self.relu(out + identity)


class ResNet34Encoder(nn.Module):
    """ResNet-34 without its average pooling and fully connected head.

    ``forward`` returns five feature maps at 1/2 (stem), 1/4, 1/8, 1/16 and 1/32 of the input;
    their channel counts are in ``self.channels``.
    """

    def __init__(self, in_channels: int = 3, width: float = 1.0) -> None:
        super().__init__()
        stage_channels = [scaled_channels(c, width) for c in RESNET34_CHANNELS]
        stem = stage_channels[0]
        self.stem = nn.Sequential(
            nn.Conv2d(in_channels, stem, 7, 2, 3, bias=False), nn.BatchNorm2d(stem), nn.ReLU(inplace=True)
        )
        self.maxpool = nn.MaxPool2d(3, 2, 1)
        layers = []
        previous = stem
        for index, (blocks, channels) in enumerate(zip(RESNET34_BLOCKS, stage_channels)):
            stride = 1 if index == 0 else 2
            stage = [BasicBlock(previous, channels, stride)]
            stage += [BasicBlock(channels, channels) for _ in range(blocks - 1)]
            layers.append(nn.Sequential(*stage))
            previous = channels
        self.layers = nn.ModuleList(layers)
        self.channels: tuple[int, ...] = (stem, *stage_channels)
        for module in self.modules():
            if isinstance(module, nn.Conv2d):
                nn.init.kaiming_normal_(module.weight, mode="fan_out", nonlinearity="relu")

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        features = [self.stem(x)]
        out = self.maxpool(features[0])
        for layer in self.layers:
            out = layer(out)
            features.append(out)
        return features
