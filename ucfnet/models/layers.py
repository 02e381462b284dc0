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


def _onednn_ready(x: torch.Tensor) -> bool:
    return x.device.type == "cpu" and x.dtype == torch.float32 and torch.backends.mkldnn.is_available()


class Conv3d(nn.Conv3d):
    """``nn.Conv3d`` that always takes the oneDNN kernel on CPU.

    PyTorch's backend heuristic sends batch-1 volumes with N·C·D·H ≤ 20480 (the 1/16 and 1/32
    volumes, every hourglass bottleneck) to its unvectorised ``slow_conv3d``, several times
    slower; the convolution computed is the same, only the kernel differs.
    """

    def _conv_forward(self, x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor | None) -> torch.Tensor:
        if self.padding_mode == "zeros" and _onednn_ready(x):
            return torch.mkldnn_convolution(x, weight, bias, self.padding, self.stride, self.dilation, self.groups)
        return super()._conv_forward(x, weight, bias)


# Kernel taps of a stride-2, kernel-3, padding-1 transposed convolution, per output parity along
# one axis: even outputs 2m read input m through tap 1; odd outputs 2m+1 read input m through
# tap 2 and input m+1 through tap 0.
_PARITY_TAPS = ((1,), (2, 0))


class UpConv3d(nn.ConvTranspose3d):
    """``ConvTranspose3d(k=3, stride=2, padding=1, output_padding=1)``, same parameters, computed on
    CPU as eight stride-1 oneDNN convolutions, one per output parity (sub-pixel decomposition).

    Exactly the 27 taps of the transposed convolution (no zero-inserted input); PyTorch has no
    fast CPU kernel for 3D transposed convolutions.
    """

    def __init__(self, in_channels: int, out_channels: int) -> None:
        super().__init__(in_channels, out_channels, 3, stride=2, padding=1, output_padding=1, bias=False)

    def forward(self, x: torch.Tensor, output_size: list[int] | None = None) -> torch.Tensor:
        if output_size is not None or not _onednn_ready(x):
            return super().forward(x, output_size)
        batch, _, depth, height, width = x.shape
        padded = F.pad(x, (0, 1, 0, 1, 0, 1))
        out = x.new_empty(batch, self.out_channels, 2 * depth, 2 * height, 2 * width)
        out = out.contiguous(memory_format=_memory_format(x))
        weight = self.weight.transpose(0, 1)  # (C_out, C_in, k, k, k): a regular convolution's layout
        for pd, taps_d in enumerate(_PARITY_TAPS):
            for ph, taps_h in enumerate(_PARITY_TAPS):
                for pw, taps_w in enumerate(_PARITY_TAPS):
                    kernel = weight[:, :, taps_d][:, :, :, taps_h][:, :, :, :, taps_w]
                    source = padded[
                        :, :, : depth + len(taps_d) - 1, : height + len(taps_h) - 1, : width + len(taps_w) - 1
                    ]
                    out[:, :, pd::2, ph::2, pw::2] = torch.mkldnn_convolution(
                        source, kernel.contiguous(), None, (0, 0, 0), (1, 1, 1), (1, 1, 1), 1
                    )
        return out


def _memory_format(x: torch.Tensor) -> torch.memory_format:
    if x.dim() == 5 and x.is_contiguous(memory_format=torch.channels_last_3d) and not x.is_contiguous():
        return torch.channels_last_3d
    return torch.contiguous_format


def conv_bn_3d(in_channels: int, out_channels: int, kernel: int = 3, stride: int = 1) -> nn.Sequential:
    """3D convolution over (disparity, height, width) followed by batch norm."""
    return nn.Sequential(Conv3d(in_channels, out_channels, kernel, stride, kernel // 2, bias=False), nn.BatchNorm3d(out_channels))


def conv_bn_act_3d(in_channels: int, out_channels: int, kernel: int = 3, stride: int = 1) -> nn.Sequential:
    """3D convolution, batch norm and the switchable activation."""
    return nn.Sequential(*conv_bn_3d(in_channels, out_channels, kernel, stride), Activation())


def deconv_bn_3d(in_channels: int, out_channels: int) -> nn.Sequential:
    """Stride-2 3D transposed convolution (doubles D, H and W exactly) followed by batch norm."""
    return nn.Sequential(UpConv3d(in_channels, out_channels), nn.BatchNorm3d(out_channels))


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
