"""Combined cost volumes (paper eq. 1): concatenation features ‖ group-wise correlation.

Two builders, both vectorised (no Python loop over disparities):

* ``dense_combined_volume`` — every integer disparity 0..D−1 (the fused volumes at 1/8–1/32);
* ``sampled_combined_volume`` — per-pixel, real-valued hypotheses (the cascade volumes at 1/4,
  1/2), with the right features linearly interpolated along the epipolar line.

Volumes are (B, C, D, H, W) tensors for ``Conv3d``, stored channels-last (``channels_last_3d``). Where the right-view position x − d falls
outside the image the right features are zero; in the dense volume the left half of the
concatenation is zeroed there too, so a cell is either fully observed or empty.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F


def _check_groups(channels: int, groups: int) -> None:
    if groups < 1 or channels % groups:
        raise ValueError(f"group-wise correlation: {channels} feature channels do not split into {groups} groups")


def group_correlation(left: torch.Tensor, right: torch.Tensor, groups: int) -> torch.Tensor:
    """Mean over each channel group of ``left * right``: (B, C, …) × (B, C, …) → (B, groups, …)."""
    channels = left.shape[1]
    _check_groups(channels, groups)
    product = left * right
    return product.view(product.shape[0], groups, channels // groups, *product.shape[2:]).mean(dim=2)


def _shifted_right(right: torch.Tensor, num_disparities: int) -> torch.Tensor:
    """(B, C, H, W) → (B, C, D, H, W) view-then-copy with ``out[:, :, d, :, x] = right[..., x − d]``
    (zero for x < d). One pad + unfold (a strided view) + one copy, instead of a loop over d."""
    padded = F.pad(right, (num_disparities - 1, 0))
    windows = padded.unfold(3, right.shape[-1], 1)  # (B, C, H, D, W); window k holds shift D-1-k
    return windows.flip(3).permute(0, 1, 3, 2, 4)


def valid_shift_mask(num_disparities: int, width: int, device: torch.device, dtype: torch.dtype) -> torch.Tensor:
    """(D, 1, W) mask, 1 where x − d ≥ 0 (the right-view pixel exists)."""
    d = torch.arange(num_disparities, device=device).view(-1, 1, 1)
    x = torch.arange(width, device=device).view(1, 1, -1)
    return (x >= d).to(dtype)


def dense_combined_volume(
    left_gwc: torch.Tensor,
    right_gwc: torch.Tensor,
    left_concat: torch.Tensor,
    right_concat: torch.Tensor,
    num_disparities: int,
    groups: int,
) -> torch.Tensor:
    """Dense volume over disparities 0..D−1: channels ``[concat_left, concat_right, gwc]``,
    (B, 2·C_concat + groups, D, H, W) in ``channels_last_3d`` memory format."""
    mask = valid_shift_mask(num_disparities, left_concat.shape[-1], left_concat.device, left_concat.dtype)
    volume = torch.cat(
        (
            left_concat.unsqueeze(2) * mask,
            _shifted_right(right_concat, num_disparities),
            group_correlation(left_gwc.unsqueeze(2), _shifted_right(right_gwc, num_disparities), groups),
        ),
        dim=1,
    )
    # channels_last_3d: oneDNN's 3D convolutions run markedly faster on it.
    return volume.contiguous(memory_format=torch.channels_last_3d)


def _channels_last(x: torch.Tensor) -> torch.Tensor:
    """(B, C, H, W) → (B, H, W, C) contiguous: one feature vector per pixel, for row gathers."""
    return x.permute(0, 2, 3, 1).contiguous()


def warp_right(right: torch.Tensor, hypotheses: torch.Tensor) -> torch.Tensor:
    """Right features sampled at x − d for every per-pixel hypothesis d (linear interpolation
    along x, zeros outside the image): (B, C, H, W) × (B, N, H, W) → (B, N, H, W, C), channels last.

    Exact two-tap interpolation: two row gathers (``index_select`` of whole C-vectors) from a
    zero-bordered channels-last copy, then a ``lerp``; gradients reach ``hypotheses`` through the
    interpolation weights.
    """
    batch, channels, height, width = right.shape
    num = hypotheses.shape[1]
    x = torch.arange(width, device=right.device, dtype=hypotheses.dtype)
    # Positions in a copy padded with one zero column each side; clamping to the borders keeps
    # out-of-image samples on the zero columns (value and gradient 0 there).
    position = (x - hypotheses + 1.0).clamp(0.0, width + 1.0)
    base = position.detach().floor().clamp_(max=width)
    weight = (position - base).unsqueeze(-1)
    table = _channels_last(F.pad(right, (1, 1))).view(-1, channels)
    rows = torch.arange(batch * height, device=right.device).view(batch, 1, height, 1) * (width + 2)
    index = (base.long() + rows).view(-1)
    low = table.index_select(0, index).view(batch, num, height, width, channels)
    high = table.index_select(0, index + 1).view(batch, num, height, width, channels)
    return torch.lerp(low, high, weight)


def sampled_combined_volume(
    left_gwc: torch.Tensor,
    right_gwc: torch.Tensor,
    left_concat: torch.Tensor,
    right_concat: torch.Tensor,
    hypotheses: torch.Tensor,
    groups: int,
) -> torch.Tensor:
    """Volume over per-pixel hypotheses (B, N, H, W): channels ``[concat_left, concat_right, gwc,
    hypothesis value]`` → (B, 2·C_concat + groups + 1, N, H, W) in ``channels_last_3d`` memory
    format. The hypothesis value is an input channel because, unlike the dense volume, plane n
    means a different disparity at every pixel."""
    batch, concat_channels, height, width = left_concat.shape
    num = hypotheses.shape[1]
    gwc_channels = left_gwc.shape[1]
    _check_groups(gwc_channels, groups)
    # One gather for both feature kinds: gwc channels first, concat channels after.
    warped = warp_right(torch.cat((right_gwc, right_concat), dim=1), hypotheses)
    warped_gwc, warped_concat = warped[..., :gwc_channels], warped[..., gwc_channels:]
    correlation = (_channels_last(left_gwc).unsqueeze(1) * warped_gwc).view(
        batch, num, height, width, groups, gwc_channels // groups
    ).mean(dim=-1)
    volume = torch.cat(
        (
            _channels_last(left_concat).unsqueeze(1).expand(batch, num, height, width, concat_channels),
            warped_concat,
            correlation,
            hypotheses.unsqueeze(-1),
        ),
        dim=-1,
    )
    return volume.permute(0, 4, 1, 2, 3)
