"""Pyramid feature extraction (paper §3.2.1): a U-Net-like encoder of five residual blocks
(1/2 … 1/32) with spatial pyramid pooling on the deepest map, a decoder back to 1/2, and at every
scale the two feature heads the cost volumes are built from: group-wise-correlation features
and (narrow) concatenation features."""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from ucfnet.models.stereo.layers import Activation, ResidualBlock, conv_bn_act, scale

# Scales are named by their exponent: scale i is 1/2^i of the (padded) input.
SCALES = (1, 2, 3, 4, 5)
ENCODER_CHANNELS = {1: 64, 2: 128, 3: 192, 4: 256, 5: 512}
STEM_CHANNELS = 32
# Group-wise correlation: number of groups and channels per group at each scale (width 1.0).
GWC_GROUPS = {1: 20, 2: 40, 3: 40, 4: 40, 5: 40}
GWC_CHANNELS_PER_GROUP = {1: 4, 2: 4, 3: 4, 4: 8, 5: 8}
# Concatenation features: hidden and output channels of each head (width 1.0).
CONCAT_HIDDEN = {1: 32, 2: 128, 3: 128, 4: 128, 5: 128}
CONCAT_CHANNELS = {1: 6, 2: 12, 3: 12, 4: 12, 5: 12}
SPP_BINS = (1, 2, 4, 8)


@dataclass(frozen=True)
class FeaturePlan:
    """Channel counts of the feature heads at one scale (after ``width`` scaling)."""

    groups: int
    gwc_channels: int
    concat_channels: int


def feature_plan(width: float) -> dict[int, FeaturePlan]:
    """Per-scale feature channel counts; GWC channels are ``groups × per-group`` so groups divide them."""
    plan = {}
    for i in SCALES:
        groups = scale(GWC_GROUPS[i], width)
        plan[i] = FeaturePlan(groups, groups * GWC_CHANNELS_PER_GROUP[i], scale(CONCAT_CHANNELS[i], width))
    return plan


class SpatialPyramidPooling(nn.Module):
    """Average-pool the deepest map to a few bin grids, 1×1 conv each, upsample and add back.

    Summation fusion keeps the channel count: ``act((x + ¼ Σ path_k(x)) / 2)``. Bins are capped at
    the map size, so tiny inputs still work.
    """

    def __init__(self, channels: int) -> None:
        super().__init__()
        self.paths = nn.ModuleList(conv_bn_act(channels, channels, 1) for _ in SPP_BINS)
        self.act = Activation()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h, w = x.shape[-2:]
        fused = x.clone()
        for bins, path in zip(SPP_BINS, self.paths):
            pooled = F.adaptive_avg_pool2d(x, (min(bins, h), min(bins, w)))
            fused.add_(F.interpolate(path(pooled), size=(h, w), mode="bilinear", align_corners=False), alpha=0.25)
        return self.act(fused.mul_(0.5))


class FeatureHead(nn.Sequential):
    """3×3 conv-BN-activation then a 1×1 projection: turns decoder features into volume features."""

    def __init__(self, in_channels: int, hidden: int, out_channels: int) -> None:
        super().__init__(conv_bn_act(in_channels, hidden), nn.Conv2d(hidden, out_channels, 1, bias=False))


class Upsample(nn.Sequential):
    """Nearest ×2 upsampling then 3×3 conv-BN-activation (one decoder step)."""

    def __init__(self, in_channels: int, out_channels: int) -> None:
        super().__init__(nn.Upsample(scale_factor=2, mode="nearest"), conv_bn_act(in_channels, out_channels))


class PyramidFeatures(nn.Module):
    """U-Net-like extractor. ``forward`` returns ``{scale: (gwc_features, concat_features)}`` for
    scales 1..5 (1/2 … 1/32 of the input, whose sides must be multiples of 32)."""

    def __init__(self, width: float = 1.0) -> None:
        super().__init__()
        enc = {i: scale(c, width) for i, c in ENCODER_CHANNELS.items()}
        stem = scale(STEM_CHANNELS, width)
        self.plan = feature_plan(width)
        self.stem = nn.Sequential(conv_bn_act(3, stem, 3, 2), conv_bn_act(stem, stem), conv_bn_act(stem, stem))
        # Five residual blocks: 1/2 (stride 1 after the stride-2 stem), then 1/4, 1/8, 1/16, 1/32.
        self.encoder = nn.ModuleList(
            [ResidualBlock(stem, enc[1], 1)] + [ResidualBlock(enc[i - 1], enc[i], 2) for i in SCALES[1:]]
        )
        self.spp = SpatialPyramidPooling(enc[5])
        # Decoder: upsample scale i+1 to scale i, concatenate with the encoder skip, fuse.
        self.up = nn.ModuleDict({str(i): Upsample(enc[i + 1], enc[i]) for i in SCALES[:-1]})
        self.fuse = nn.ModuleDict({str(i): conv_bn_act(2 * enc[i], enc[i]) for i in SCALES[:-1]})
        self.gwc_heads = nn.ModuleDict(
            {str(i): FeatureHead(enc[i], self.plan[i].gwc_channels, self.plan[i].gwc_channels) for i in SCALES}
        )
        self.concat_heads = nn.ModuleDict(
            {
                str(i): FeatureHead(enc[i], scale(CONCAT_HIDDEN[i], width), self.plan[i].concat_channels)
                for i in SCALES
            }
        )

    def forward(self, image: torch.Tensor) -> dict[int, tuple[torch.Tensor, torch.Tensor]]:
        skips = {}
        x = self.stem(image)
        for i, block in zip(SCALES, self.encoder):
            x = block(x)
            skips[i] = x
        decoded = {5: self.spp(skips[5])}
        for i in reversed(SCALES[:-1]):
            up = self.up[str(i)](decoded[i + 1])
            decoded[i] = self.fuse[str(i)](torch.cat((skips[i], up), dim=1))
        return {i: (self.gwc_heads[str(i)](decoded[i]), self.concat_heads[str(i)](decoded[i])) for i in SCALES}
