"""Uncertainty-based cascade cost volume (paper §3.2.3, eqs. 4–5).

From the previous stage's disparity d̂ and pixel-level uncertainty U (both at its resolution),
the next stage searches ``d̂ ± ((α + 1)·√U + β)``, upsampled bilinearly to twice the resolution
(values ×2), and samples N hypothesis planes uniformly in that range. α and β are learned per
stage and start at 0.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from ucfnet.models.ops.cost_volume import sampled_combined_volume
from ucfnet.models.stereo.aggregation import CostHead, Hourglass, VolumeRegularizer
from ucfnet.models.stereo.uncertainty import soft_argmin_and_uncertainty


def upsample2(x: torch.Tensor) -> torch.Tensor:
    """(B, H, W) map → (B, 2H, 2W), bilinear. Callers scale disparity values themselves."""
    return F.interpolate(x.unsqueeze(1), scale_factor=2, mode="bilinear", align_corners=False).squeeze(1)


def uniform_hypotheses(low: torch.Tensor, high: torch.Tensor, planes: int) -> torch.Tensor:
    """``low + n (high − low) / (N − 1)`` for n = 0..N−1 (eq. 5): (B, H, W) × 2 → (B, N, H, W)."""
    steps = torch.linspace(0.0, 1.0, planes, device=low.device, dtype=low.dtype).view(1, -1, 1, 1)
    return low.unsqueeze(1) + (high - low).unsqueeze(1) * steps


class CascadeStage(nn.Module):
    """One cascade stage: search range from the coarser stage, sampled combined volume,
    aggregation (regulariser, two hourglasses, output module) and soft-argmin.

    Args:
        gwc_groups, concat_channels: feature plan at this stage's scale.
        channels: width of the 3D aggregation.
        planes: number of hypothesis planes N.
        max_disparity: upper clamp of the search range, in pixels of this stage's resolution.
    """

    def __init__(self, gwc_groups: int, concat_channels: int, channels: int, planes: int, max_disparity: float):
        super().__init__()
        self.groups = gwc_groups
        self.planes = planes
        self.max_disparity = float(max_disparity)
        self.alpha = nn.Parameter(torch.zeros(1))
        self.beta = nn.Parameter(torch.zeros(1))
        self.regularizer = VolumeRegularizer(gwc_groups + 2 * concat_channels + 1, channels)
        self.hourglasses = nn.Sequential(Hourglass(channels), Hourglass(channels))
        self.head = CostHead(channels)

    def search_range(self, disparity: torch.Tensor, uncertainty: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Eq. 4 at the coarser scale, then ×2 upsampled to this stage's scale.

        The coarse estimate is detached: each stage is supervised by its own loss, and √U has an
        infinite derivative at U = 0. α and β stay in the graph and learn through the sampled
        hypotheses. A range narrower than N − 1 pixels (a confident, unimodal pixel) is widened
        symmetrically to one-pixel plane spacing so the planes never collapse onto one value;
        the range is then kept inside [0, max_disparity].
        """
        sigma = uncertainty.detach().sqrt()
        centre = disparity.detach()
        half = (self.alpha + 1.0) * sigma + self.beta
        low = upsample2(centre - half) * 2.0
        high = upsample2(centre + half) * 2.0
        shortfall = ((self.planes - 1) - (high - low)).clamp_min(0.0) * 0.5
        low = (low - shortfall).clamp(0.0, self.max_disparity)
        high = (high + shortfall).clamp(0.0, self.max_disparity)
        return low, high

    def forward(
        self,
        features: tuple[torch.Tensor, torch.Tensor],
        right_features: tuple[torch.Tensor, torch.Tensor],
        disparity: torch.Tensor,
        uncertainty: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Returns this stage's (disparity, U, hypotheses) at its resolution, disparity in its pixels."""
        low, high = self.search_range(disparity, uncertainty)
        hypotheses = uniform_hypotheses(low, high, self.planes)
        (left_gwc, left_concat), (right_gwc, right_concat) = features, right_features
        volume = sampled_combined_volume(left_gwc, right_gwc, left_concat, right_concat, hypotheses, self.groups)
        cost = self.head(self.hourglasses(self.regularizer(volume)))
        new_disparity, new_uncertainty = soft_argmin_and_uncertainty(cost, hypotheses)
        return new_disparity, new_uncertainty, hypotheses
