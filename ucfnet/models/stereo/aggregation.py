"""3D cost aggregation (paper §3.2.2, Fig. 3): the four-convolution regulariser with a skip,
the stacked hourglass, the multi-scale cost volume fusion, and the output module."""

from __future__ import annotations

import torch
from torch import nn

from ucfnet.models.ops.conv3d import Conv3d
from ucfnet.models.stereo.layers import Activation, conv_bn_3d, conv_bn_act_3d, deconv_bn_3d


class VolumeRegularizer(nn.Module):
    """Four 3D convolutions with a skip connection: two to enter ``channels``, then two more
    whose output is added back (the first regularisation of every cost volume)."""

    def __init__(self, in_channels: int, channels: int) -> None:
        super().__init__()
        self.enter = nn.Sequential(conv_bn_act_3d(in_channels, channels), conv_bn_act_3d(channels, channels))
        self.residual = nn.Sequential(conv_bn_act_3d(channels, channels), conv_bn_3d(channels, channels))

    def forward(self, volume: torch.Tensor) -> torch.Tensor:
        x = self.enter(volume)
        return self.residual(x).add_(x)


class Hourglass(nn.Module):
    """3D encoder-decoder: two stride-2 stages (×2 then ×4 channels), transposed-conv decoder with
    1×1×1 projected skips. D, H and W must be divisible by 4."""

    def __init__(self, channels: int) -> None:
        super().__init__()
        c = channels
        self.down1 = nn.Sequential(conv_bn_act_3d(c, 2 * c, stride=2), conv_bn_act_3d(2 * c, 2 * c))
        self.down2 = nn.Sequential(conv_bn_act_3d(2 * c, 4 * c, stride=2), conv_bn_act_3d(4 * c, 4 * c))
        self.up2 = deconv_bn_3d(4 * c, 2 * c)
        self.up1 = deconv_bn_3d(2 * c, c)
        self.skip2 = conv_bn_3d(2 * c, 2 * c, kernel=1)
        self.skip1 = conv_bn_3d(c, c, kernel=1)
        self.act2 = Activation()
        self.act1 = Activation()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        half = self.down1(x)
        quarter = self.down2(half)
        half = self.act2(self.up2(quarter).add_(self.skip2(half)))
        return self.act1(self.up1(half).add_(self.skip1(x)))


class CostVolumeFusion(nn.Module):
    """Fuse the regularised 1/8, 1/16 and 1/32 volumes (Fig. 3): a stride-2 3D conv takes the
    finer volume down one scale, it is concatenated with that scale's own volume and one 3D conv
    brings the channels back to a fixed size; twice. A transposed-conv decoder with skips then
    returns to 1/8. Every volume halves D along with H and W, so the scales line up."""

    def __init__(self, channels: int, coarse_channels: int) -> None:
        super().__init__()
        c = channels
        self.down1 = Conv3d(c, 2 * c, 3, stride=2, padding=1, bias=False)
        self.merge1 = nn.Sequential(conv_bn_act_3d(2 * c + coarse_channels, 2 * c), conv_bn_act_3d(2 * c, 2 * c))
        self.down2 = Conv3d(2 * c, 4 * c, 3, stride=2, padding=1, bias=False)
        self.merge2 = nn.Sequential(conv_bn_act_3d(4 * c + coarse_channels, 4 * c), conv_bn_act_3d(4 * c, 4 * c))
        self.up2 = deconv_bn_3d(4 * c, 2 * c)
        self.up1 = deconv_bn_3d(2 * c, c)
        self.skip2 = conv_bn_3d(2 * c, 2 * c, kernel=1)
        self.skip1 = conv_bn_3d(c, c, kernel=1)
        self.act2 = Activation()
        self.act1 = Activation()

    def forward(self, volume8: torch.Tensor, volume16: torch.Tensor, volume32: torch.Tensor) -> torch.Tensor:
        x16 = self.merge1(torch.cat((self.down1(volume8), volume16), dim=1))
        x32 = self.merge2(torch.cat((self.down2(x16), volume32), dim=1))
        x16 = self.act2(self.up2(x32).add_(self.skip2(x16)))
        return self.act1(self.up1(x16).add_(self.skip1(volume8)))


class CostHead(nn.Sequential):
    """Output module: two more 3D convolutions down to a 1-channel volume, returned as (B, D, H, W)."""

    def __init__(self, channels: int) -> None:
        super().__init__(conv_bn_act_3d(channels, channels), Conv3d(channels, 1, 3, padding=1, bias=False))

    def forward(self, volume: torch.Tensor) -> torch.Tensor:
        return super().forward(volume).squeeze(1)
