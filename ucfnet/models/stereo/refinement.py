"""Attention-based disparity refinement (paper §3.2.4, eqs. 6–8).

    f_input = Conv(d⁰)                          stacked 3×3 conv-BN-activation layers
    f_P, f_Q, f_V = P(f_input), Q(f_input), V(f_input)   1×1 convolutions
    Weight = softmax(f_Q ⊗ f_V)                 f_Q: C×HW, f_V: HW×C → C×C channel attention
    d_residual = Conv(Weight ⊗ f_P + f_input)
    d_refined = d_residual + d⁰

The only input is the upsampled disparity d⁰ (the paper's ablation finds that adding the left
image, its features or the uncertainty map brings no gain).
"""

from __future__ import annotations

import torch
from torch import nn

from ucfnet.models.stereo.layers import conv_bn_act, scale

REFINEMENT_CHANNELS = 32
INPUT_LAYERS = 3


class AttentionRefinement(nn.Module):
    """Channel-attention residual refinement of a full-resolution disparity map.

    Args:
        max_disp: the disparity range; the input is divided by it so the first layer sees O(1)
            values whatever the range (the residual comes back in pixels).
        width: channel multiplier.
    """

    def __init__(self, max_disp: int, width: float = 1.0) -> None:
        super().__init__()
        c = scale(REFINEMENT_CHANNELS, width, minimum=4)
        self.input_scale = 1.0 / float(max_disp)
        layers = [conv_bn_act(1, c)] + [conv_bn_act(c, c) for _ in range(INPUT_LAYERS - 1)]
        self.encode = nn.Sequential(*layers)
        self.p = nn.Conv2d(c, c, 1)
        self.q = nn.Conv2d(c, c, 1)
        self.v = nn.Conv2d(c, c, 1)
        self.residual = nn.Conv2d(c, 1, 3, padding=1)

    def reset_residual(self) -> None:
        """Zero the last convolution so an untrained module is the identity (refined = d⁰)."""
        nn.init.zeros_(self.residual.weight)
        nn.init.zeros_(self.residual.bias)

    def forward(self, disparity: torch.Tensor) -> torch.Tensor:
        """(B, H, W) disparity in pixels → refined (B, H, W)."""
        f_input = self.encode((disparity * self.input_scale).unsqueeze(1))
        batch, channels, height, width = f_input.shape
        f_p = self.p(f_input).flatten(2)  # B × C × HW
        f_q = self.q(f_input).flatten(2)  # B × C × HW
        f_v = self.v(f_input).flatten(2).transpose(1, 2)  # B × HW × C
        # Channel affinities averaged over pixels, so the softmax temperature does not grow
        # with the image size (a raw sum over HW would saturate it on large images).
        weight = torch.softmax(torch.bmm(f_q, f_v) / (height * width), dim=-1)  # B × C × C
        attended = torch.bmm(weight, f_p).view(batch, channels, height, width)
        residual = self.residual(attended + f_input).squeeze(1)
        return disparity + residual
