"""Fold-ASPP (GateNet, Zhao et al., ECCV 2020): atrous spatial pyramid pooling on a folded map.

"Fold" is a space-to-depth rearrangement: every 2×2 neighbourhood becomes one position with four
times the channels, so each atrous tap of the pyramid sees a whole local patch instead of one
pixel. After the pyramid the map is unfolded (depth-to-space) back to the input resolution.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from ucfnet.models.inputs import crop_to, pad_to_multiple

#: atrous rates of the 3×3 branches on the folded map (GateNet uses 2, 4 and 6)
FOLD_ASPP_RATES = (2, 4, 6)
FOLD_FACTOR = 2


#: smallest channel group of the group norms (a group of one channel over a 1×1 map would be all 0)
MIN_GROUP_SIZE = 4


def conv_gn_relu(in_channels: int, out_channels: int, kernel: int = 3, dilation: int = 1) -> nn.Sequential:
    """Convolution ("same" padding), group norm, ReLU.

    Group norm rather than batch norm: the folded map is 1/64 of the input, often 1×1 on small
    training crops, where batch statistics over a batch of one do not exist.
    """
    groups = math.gcd(out_channels, 8)
    if out_channels // groups < MIN_GROUP_SIZE:
        groups = 1
    padding = dilation * (kernel // 2)
    return nn.Sequential(
        nn.Conv2d(in_channels, out_channels, kernel, padding=padding, dilation=dilation, bias=False),
        nn.GroupNorm(groups, out_channels),
        nn.ReLU(inplace=True),
    )


class FoldASPP(nn.Module):
    """Reduce → fold (2×2 space-to-depth) → ASPP → fuse → unfold → project; keeps H and W.

    ``out_channels`` must be a multiple of 4: the map is reduced to ``out_channels // 4`` channels
    before folding so that the folded map has ``out_channels`` channels (GateNet folds the full
    width, which makes its atrous branches ~16× heavier; see docs/area_and_mono.md). Odd sizes are
    replicate-padded to even before folding and cropped back after unfolding.
    """

    def __init__(self, in_channels: int, out_channels: int, rates: tuple[int, ...] = FOLD_ASPP_RATES) -> None:
        super().__init__()
        if out_channels % (FOLD_FACTOR * FOLD_FACTOR):
            raise ValueError(f"FoldASPP out_channels must be a multiple of 4, got {out_channels}")
        reduced = out_channels // (FOLD_FACTOR * FOLD_FACTOR)
        folded = out_channels
        branch = max(MIN_GROUP_SIZE, folded // 4)
        self.reduce = conv_gn_relu(in_channels, reduced)
        self.branches = nn.ModuleList(
            [conv_gn_relu(folded, branch, kernel=1)] + [conv_gn_relu(folded, branch, dilation=r) for r in rates]
        )
        self.image_pool = conv_gn_relu(folded, branch, kernel=1)  # image-level branch on the pooled map
        self.fuse = conv_gn_relu(branch * (len(rates) + 2), folded, kernel=1)
        self.project = conv_gn_relu(reduced, out_channels, kernel=1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        reduced, size = pad_to_multiple(self.reduce(x), FOLD_FACTOR)
        folded = F.pixel_unshuffle(reduced, FOLD_FACTOR)
        pooled = self.image_pool(F.adaptive_avg_pool2d(folded, 1)).expand(-1, -1, *folded.shape[-2:])
        pyramid = [branch(folded) for branch in self.branches] + [pooled]
        fused = self.fuse(torch.cat(pyramid, dim=1))
        unfolded = crop_to(F.pixel_shuffle(fused, FOLD_FACTOR), size)
        return self.project(unfolded)
