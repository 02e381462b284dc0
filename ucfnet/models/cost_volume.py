"""Combined cost volumes (paper eq. 1): concatenation features ‖ group-wise correlation.

Two builders, both vectorised (no Python loop over disparities):

* ``dense_combined_volume`` — every integer disparity 0..D−1 (the fused volumes at 1/8–1/32);
* ``sampled_combined_volume`` — per-pixel, real-valued hypotheses (the cascade volumes at 1/4,
  1/2), with the right features linearly interpolated along the epipolar line.

Both gather whole per-pixel feature vectors (``index_select`` on a channels-last table) from a
zero-bordered copy of the right features, so "x − d outside the image" reads zeros. In the dense
volume the left half of the concatenation is zeroed there too, so a cell is either fully
observed or empty. Volumes are (B, C, D, H, W) tensors in ``channels_last_3d`` memory format, the
layout oneDNN's 3D convolutions run fastest on.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F


def _check_groups(channels: int, groups: int) -> None:
    if groups < 1 or channels % groups:
        raise ValueError(f"group-wise correlation: {channels} feature channels do not split into {groups} groups")


def _channels_last(x: torch.Tensor) -> torch.Tensor:
    """(B, C, H, W) → (B, H, W, C) contiguous (free when ``x`` is already channels-last)."""
    return x.permute(0, 2, 3, 1).contiguous()


def _gather_columns(right: torch.Tensor, columns: torch.Tensor, left_pad: int) -> torch.Tensor:
    """``out[b, n, h, x] = right_padded[b, :, h, columns[b, n, h, x]]`` as (B, N, H, W, C), where
    ``right_padded`` has ``left_pad`` zero columns on the left and one on the right."""
    batch, channels, height, width = right.shape
    padded_width = width + left_pad + 1
    table = _channels_last(F.pad(right, (left_pad, 1))).view(-1, channels)
    rows = torch.arange(batch * height, device=right.device).view(batch, 1, height, 1) * padded_width
    picked = table.index_select(0, (columns + rows).view(-1))
    return picked.view(*columns.shape, channels)


def _combine(
    left_gwc: torch.Tensor, left_concat: torch.Tensor, right: torch.Tensor, groups: int, extra: list[torch.Tensor]
) -> torch.Tensor:
    """Channels-last pieces → (B, C, N, H, W) channels_last_3d volume ``[concat_l, concat_r, gwc, *extra]``.

    ``left_gwc`` (B, 1, H, W, Cg) and ``left_concat`` (B, N|1, H, W, Cc) are the left features,
    ``right`` (B, N, H, W, Cg + Cc) the matched right features (gwc channels first)."""
    gwc_channels = left_gwc.shape[-1]
    _check_groups(gwc_channels, groups)
    batch, num, height, width, _ = right.shape
    # Group means as one matrix product with a block matrix of 1/(channels per group): the same
    # sums, much faster than a reduction over a tiny innermost axis.
    per_group = gwc_channels // groups
    group_mean = torch.eye(groups, dtype=right.dtype, device=right.device).repeat_interleave(per_group, dim=0)
    product = left_gwc * right[..., :gwc_channels]
    correlation = (product.view(-1, gwc_channels) @ group_mean.div_(per_group)).view(batch, num, height, width, groups)
    left_concat = left_concat.expand(batch, num, height, width, left_concat.shape[-1])
    volume = torch.cat((left_concat, right[..., gwc_channels:], correlation, *extra), dim=-1)
    return volume.permute(0, 4, 1, 2, 3)


def dense_combined_volume(
    left_gwc: torch.Tensor,
    right_gwc: torch.Tensor,
    left_concat: torch.Tensor,
    right_concat: torch.Tensor,
    num_disparities: int,
    groups: int,
) -> torch.Tensor:
    """Dense volume over disparities 0..D−1 from (B, C, H, W) features: channels
    ``[concat_left, concat_right, gwc]``, (B, 2·C_concat + groups, D, H, W)."""
    batch, _, height, width = left_concat.shape
    device = left_concat.device
    d = torch.arange(num_disparities, device=device).view(1, -1, 1, 1)
    x = torch.arange(width, device=device).view(1, 1, 1, -1)
    # Column x − d in a copy with D zero columns on the left: x < d lands on a zero column.
    columns = (x - d + num_disparities).expand(batch, num_disparities, height, width)
    right = _gather_columns(torch.cat((right_gwc, right_concat), dim=1), columns, num_disparities)
    observed = (x >= d).unsqueeze(-1).to(left_concat.dtype)  # (1, D, 1, W, 1)
    left_concat = _channels_last(left_concat).unsqueeze(1) * observed
    return _combine(_channels_last(left_gwc).unsqueeze(1), left_concat, right, groups, [])


def warp_right(right: torch.Tensor, hypotheses: torch.Tensor) -> torch.Tensor:
    """Right features sampled at x − d for every per-pixel hypothesis d (linear interpolation
    along x, zeros outside the image): (B, C, H, W) × (B, N, H, W) → (B, N, H, W, C), channels last.

    Exact two-tap interpolation from two column gathers and a ``lerp``; gradients reach
    ``hypotheses`` through the interpolation weights.
    """
    width = right.shape[-1]
    x = torch.arange(width, device=right.device, dtype=hypotheses.dtype)
    # Positions in a copy padded with one zero column each side; clamping to the borders keeps
    # out-of-image samples on the zero columns (value and gradient 0 there).
    position = (x - hypotheses + 1.0).clamp(0.0, width + 1.0)
    base = position.detach().floor().clamp_(max=width)
    weight = (position - base).unsqueeze(-1)
    index = base.long()
    low = _gather_columns(right, index, 1)
    high = _gather_columns(right, index + 1, 1)
    return torch.lerp(low, high, weight)


def sampled_combined_volume(
    left_gwc: torch.Tensor,
    right_gwc: torch.Tensor,
    left_concat: torch.Tensor,
    right_concat: torch.Tensor,
    hypotheses: torch.Tensor,
    groups: int,
) -> torch.Tensor:
    """Volume over per-pixel hypotheses (B, N, H, W) from (B, C, H, W) features: channels
    ``[concat_left, concat_right, gwc, hypothesis value]`` → (B, 2·C_concat + groups + 1, N, H, W).
    The hypothesis value is an input channel because, unlike the dense volume, plane n means a
    different disparity at every pixel."""
    right = warp_right(torch.cat((right_gwc, right_concat), dim=1), hypotheses)
    return _combine(
        _channels_last(left_gwc).unsqueeze(1),
        _channels_last(left_concat).unsqueeze(1),
        right,
        groups,
        [hypotheses.unsqueeze(-1)],
    )
