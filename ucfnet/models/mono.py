"""Monocular depth network trained on the stereo pseudo-labels (the paper's BTS/LapDepth experiments).

A U-Net in the spirit of BTS: the in-house ResNet-34 encoder, a decoder that upsamples ×2 per
stage with skip connections from the encoder, coarse depth predictions at 1/8, 1/4 and 1/2 fed
(upsampled) into the next finer stage as BTS feeds its lower-resolution depth estimates forward,
and a full-resolution sigmoid output scaled to (MIN_DEPTH, max_depth) metres.
"""

from __future__ import annotations

import torch
from torch import nn

from ucfnet.errors import ConfigError
from ucfnet.models.conv_blocks import conv_bn_relu, resize_bilinear
from ucfnet.models.inputs import check_image_batch, crop_to, imagenet_normalize, pad_to_multiple
from ucfnet.models.resnet import ResNet34Encoder, scaled_channels

INPUT_MULTIPLE = 32
#: decoder widths at 1/16, 1/8, 1/4, 1/2 and full resolution, before ``width`` scaling
DECODER_CHANNELS = (256, 128, 64, 32, 16)
#: decoder stages (indices into DECODER_CHANNELS) that emit a coarse depth for the next stage
COARSE_DEPTH_STAGES = (1, 2, 3)
#: floor of the output so that depth is strictly positive (the SILog loss takes its log)
MIN_DEPTH = 1e-3


class DecoderStage(nn.Module):
    """Upsample to the skip's size, conv, concatenate skip (and coarse depth), conv."""

    def __init__(
        self, in_channels: int, skip_channels: int, out_channels: int, with_coarse_depth: bool
    ) -> None:
        super().__init__()
        self.up_conv = conv_bn_relu(in_channels, out_channels)
        extra = 1 if with_coarse_depth else 0
        self.merge = conv_bn_relu(out_channels + skip_channels + extra, out_channels)

    def forward(self, x: torch.Tensor, size: torch.Size, extras: list[torch.Tensor]) -> torch.Tensor:
        x = self.up_conv(resize_bilinear(x, size))
        return self.merge(torch.cat([x, *[resize_bilinear(e, size) for e in extras]], dim=1))


class MonoDepthNet(nn.Module):
    """ResNet-34 U-Net depth regressor: ``forward(image (B,3,H,W) in [0,1]) -> depth (B,H,W) > 0``."""

    def __init__(self, width: float = 1.0, max_depth: float = 80.0) -> None:
        super().__init__()
        if not width > 0:
            raise ConfigError(f"MonoDepthNet width must be > 0, got {width!r}")
        if not max_depth > MIN_DEPTH:
            raise ConfigError(f"MonoDepthNet max_depth must be > {MIN_DEPTH} (metres), got {max_depth!r}")
        self.config = {"width": float(width), "max_depth": float(max_depth)}
        self.max_depth = float(max_depth)
        self.encoder = ResNet34Encoder(in_channels=3, width=width)
        skips = [*self.encoder.channels[-2::-1], 0]  # 1/16, 1/8, 1/4, 1/2, none at full size
        decoder = [scaled_channels(c, width) for c in DECODER_CHANNELS]
        previous = self.encoder.channels[-1]
        stages = []
        for index, (skip, channels) in enumerate(zip(skips, decoder)):
            with_coarse = index - 1 in COARSE_DEPTH_STAGES
            stages.append(DecoderStage(previous, skip, channels, with_coarse_depth=with_coarse))
            previous = channels
        self.stages = nn.ModuleList(stages)
        self.coarse_heads = nn.ModuleDict(
            {str(i): nn.Conv2d(decoder[i], 1, 3, padding=1) for i in COARSE_DEPTH_STAGES}
        )
        self.head = nn.Conv2d(decoder[-1], 1, 3, padding=1)

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        check_image_batch(image, "image")
        x, size = pad_to_multiple(imagenet_normalize(image), INPUT_MULTIPLE)
        features = self.encoder(x)
        skips = [*features[-2::-1], None]
        out = features[-1]
        coarse: list[torch.Tensor] = []
        for index, (stage, skip) in enumerate(zip(self.stages, skips)):
            target_size = skip.shape[-2:] if skip is not None else x.shape[-2:]
            extras = ([] if skip is None else [skip]) + coarse
            out = stage(out, target_size, extras)
            # coarse depths are normalised by max_depth (in (0,1)) so they enter on the features' scale
            coarse = []
            if index in COARSE_DEPTH_STAGES:
                coarse = [torch.sigmoid(self.coarse_heads[str(index)](out))]
        depth = MIN_DEPTH + (self.max_depth - MIN_DEPTH) * torch.sigmoid(self.head(out))
        return crop_to(depth, size)[:, 0]
