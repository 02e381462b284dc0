"""Fold-ASPP (GateNet, Zhao et al., ECCV 2020): atrous spatial pyramid pooling on a folded map.

"Fold" is a space-to-depth rearrangement: every 2×2 neighbourhood becomes one position with four
times the channels, so each atrous tap of the pyramid sees a whole local patch instead of one
pixel. After the pyramid the map is unfolded (depth-to-space) back to the input resolution.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from ucfnet.models.conv_blocks import conv_bn_relu
from ucfnet.models.inputs import crop_to, pad_to_multiple

#: atrous rates of the 3×3 branches on the folded map (GateNet uses 2, 4 and 6)
FOLD_ASPP_RATES = (2, 4, 6)
FOLD_FACTOR = 2


class FoldASPP(nn.Module):
    """Reduce → fold (2×2 space-to-depth) → ASPP → fuse → unfold → project; keeps H and W.

    ``out_channels`` must be a multiple of 4: the map is reduced to ``out_channels // 4`` channels
    before folding so that the folded map has ``out_channels`` channels (GateNet folds the full
    width, which makes its atrous branches ~16× heavier; see docs/area_and_mono.md).
    """

    def __init__(self, in_channels: int, out_channels: int, rates: tuple[int, ...] = FOLD_ASPP_RATES) -> None:
        super().__init__()
        if out_channels % (FOLD_FACTOR * FOLD_FACTOR):
            raise ValueError(f"FoldASPP out_channels must be a multiple of 4, got {out_channels}")
        reduced = out_channels // (FOLD_FACTOR * FOLD_FACTOR)
        folded = out_channels
        branch = max(8, folded // 4)
        self.reduce = conv_bn_relu(in_channels, reduced)
        self.branches = nn.ModuleList(
            [conv_bn_relu(folded, branch, kernel=1)]
            + [conv_bn_relu(folded, branch, dilation=rate) for rate in rates]
        )
        # image-level branch: its input is 1×1, where batch norm breaks at batch size 1, so no norm
        self.image_pool = nn.Sequential(nn.Conv2d(folded, branch, 1), nn.ReLU(inplace=True))
        self.fuse = conv_bn_relu(branch * (len(rates) + 2), folded, kernel=1)
        self.project = conv_bn_relu(reduced, out_channels, kernel=1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        reduced, size = pad_to_multiple(self.reduce(x), FOLD_FACTOR)
        folded = F.pixel_unshuffle(reduced, FOLD_FACTOR)
        pooled = self.image_pool(F.adaptive_avg_pool2d(folded, 1)).expand(-1, -1, *folded.shape[-2:])
        pyramid = [branch(folded) for branch in self.branches] + [pooled]
        fused = self.fuse(torch.cat(pyramid, dim=1))
        unfolded = crop_to(F.pixel_shuffle(fused, FOLD_FACTOR), size)
        return self.project(unfolded)
