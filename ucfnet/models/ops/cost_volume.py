"""Combined cost volumes (paper eq. 1): concatenation features ‖ group-wise correlation.

Two builders:

* ``dense_combined_volume`` — every integer disparity 0..D−1 (the fused volumes at 1/8–1/32),
  vectorised over disparities, differentiated by autograd;
* ``sampled_combined_volume`` — per-pixel, real-valued hypotheses (the cascade volumes at 1/4,
  1/2), with the right features linearly interpolated along the epipolar line; built plane by
  plane with a hand-written backward, because these are the largest volumes of the network.

Each has a reference beside it, built from stock PyTorch ops with autograd (a loop over shifted
slices; ``F.grid_sample`` along each row), which the ``reference`` kernels use and every device
or dtype the fast kernels are not for (``switch``), and which the tests hold the fast ones to.

Both fast builders gather whole per-pixel feature vectors (``index_select`` on a channels-last table) from a
zero-bordered copy of the right features, so "x − d outside the image" reads zeros. In the dense
volume the left half of the concatenation is zeroed there too, so a cell is either fully
observed or empty. Volumes are (B, C, D, H, W) tensors in ``channels_last_3d`` memory format, the
layout oneDNN's 3D convolutions run fastest on.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch.autograd.function import FunctionCtx, once_differentiable

from ucfnet.models.ops.switch import fast_kernels_for


def _check_groups(channels: int, groups: int) -> None:
    if groups < 1 or channels % groups:
        raise ValueError(f"group-wise correlation: {channels} feature channels do not split into {groups} groups")


def _channels_last(x: torch.Tensor) -> torch.Tensor:
    """(B, C, H, W) → (B, H, W, C) contiguous (free when ``x`` is already channels-last)."""
    return x.permute(0, 2, 3, 1).contiguous()


class _ColumnTable:
    """(B, C, H, W) right features as a channels-last (B·H·W_padded, C) table with ``left_pad``
    zero columns on the left and one on the right, and the flat offset of each row (B, H, 1)."""

    def __init__(self, right: torch.Tensor, left_pad: int) -> None:
        batch, self.channels, height, width = right.shape
        self.padded_width = width + left_pad + 1
        self.table = _channels_last(F.pad(right, (left_pad, 1))).view(-1, self.channels)
        self.rows = torch.arange(batch * height, device=right.device).view(batch, height, 1) * self.padded_width

    def gather(self, index: torch.Tensor, shape: torch.Size) -> torch.Tensor:
        """The table rows at flat ``index``, as ``shape`` × C."""
        return self.table.index_select(0, index).view(*shape, self.channels)


def _gather_columns(right: torch.Tensor, columns: torch.Tensor, left_pad: int) -> torch.Tensor:
    """``out[b, n, h, x] = right_padded[b, :, h, columns[b, n, h, x]]`` as (B, N, H, W, C), where
    ``right_padded`` has ``left_pad`` zero columns on the left and one on the right."""
    table = _ColumnTable(right, left_pad)
    return table.gather((columns + table.rows.unsqueeze(1)).view(-1), columns.shape)


def _group_mean(channels: int, groups: int, like: torch.Tensor) -> torch.Tensor:
    """(C, G) block matrix of 1/(channels per group): ``x @ it`` is the per-group mean."""
    per_group = channels // groups
    eye = torch.eye(groups, dtype=like.dtype, device=like.device)
    return eye.repeat_interleave(per_group, dim=0).div_(per_group)


def _correlation(left: torch.Tensor, right: torch.Tensor, group_mean: torch.Tensor) -> torch.Tensor:
    """Group-wise correlation (..., G) of channels-last gwc features (..., Cg), ``left`` broadcast
    against ``right``. Group means as one matrix product with the block matrix of
    :func:`_group_mean`: the same sums, much faster than a reduction over a tiny innermost axis."""
    product = left * right
    return (product.view(-1, product.shape[-1]) @ group_mean).view(*product.shape[:-1], group_mean.shape[1])


def _combine(
    left_gwc: torch.Tensor, left_concat: torch.Tensor, right: torch.Tensor, groups: int, extra: list[torch.Tensor]
) -> torch.Tensor:
    """Channels-last pieces → (B, C, N, H, W) channels_last_3d volume ``[concat_l, concat_r, gwc, *extra]``.

    ``left_gwc`` (B, 1, H, W, Cg) and ``left_concat`` (B, N|1, H, W, Cc) are the left features,
    ``right`` (B, N, H, W, Cg + Cc) the matched right features (gwc channels first)."""
    gwc_channels = left_gwc.shape[-1]
    _check_groups(gwc_channels, groups)
    batch, num, height, width, _ = right.shape
    correlation = _correlation(left_gwc, right[..., :gwc_channels], _group_mean(gwc_channels, groups, right))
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
    if not fast_kernels_for(left_gwc):
        return reference_dense_volume(left_gwc, right_gwc, left_concat, right_concat, num_disparities, groups)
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


class _PlaneSampler(_ColumnTable):
    """Right features at x − d for one hypothesis plane d (B, H, W): the two gathered columns
    of a copy padded with one zero column each side, and the linear-interpolation weight."""

    def __init__(self, right: torch.Tensor) -> None:
        super().__init__(right, 1)
        self.width = right.shape[-1]
        self.x = torch.arange(self.width, device=right.device, dtype=right.dtype)

    def positions(self, plane: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(flat index of the left tap, weight (B, H, W, 1), mask of unclamped positions)."""
        # clamping keeps out-of-image samples on the zero columns (value and gradient 0 there)
        raw = self.x - plane + 1.0
        position = raw.clamp(0.0, self.width + 1.0)
        base = position.floor().clamp_(max=self.width)
        index = (base.long() + self.rows).view(-1)
        inside = (raw >= 0.0) & (raw <= self.width + 1.0)
        return index, (position - base).unsqueeze(-1), inside

    def taps(self, index: torch.Tensor, shape: torch.Size) -> tuple[torch.Tensor, torch.Tensor]:
        """The two gathered columns, (B, H, W, C) each."""
        return self.gather(index, shape), self.gather(index + 1, shape)


class _SampledVolume(torch.autograd.Function):
    """The sampled combined volume, built one hypothesis plane at a time, with a backward of its
    own that recomputes each plane's samples from the inputs.

    Autograd through the vectorised construction keeps the gathered and interpolated right
    features and the correlation products of every plane (four full-size volumes of C channels)
    and needs as many again in its backward; this node keeps only the inputs.
    """

    @staticmethod
    def forward(ctx: FunctionCtx, left_gwc: torch.Tensor, left_concat: torch.Tensor, right: torch.Tensor,
                hypotheses: torch.Tensor, groups: int) -> torch.Tensor:
        gwc_channels, concat_channels = left_gwc.shape[1], left_concat.shape[1]
        batch, planes, height, width = hypotheses.shape
        sampler = _PlaneSampler(right)
        left = _channels_last(left_gwc)
        group_mean = _group_mean(gwc_channels, groups, right)
        volume = right.new_empty(batch, planes, height, width, 2 * concat_channels + groups + 1)
        volume[..., :concat_channels] = _channels_last(left_concat).unsqueeze(1)
        volume[..., -1] = hypotheses
        for n in range(planes):
            index, weight, _ = sampler.positions(hypotheses[:, n])
            low, high = sampler.taps(index, weight.shape[:-1])
            warped = torch.lerp(low, high, weight)
            volume[:, n, ..., concat_channels : 2 * concat_channels] = warped[..., gwc_channels:]
            volume[:, n, ..., 2 * concat_channels : -1] = _correlation(left, warped[..., :gwc_channels], group_mean)
        ctx.save_for_backward(left_gwc, left_concat, right, hypotheses)
        ctx.groups = groups
        return volume.permute(0, 4, 1, 2, 3)

    @staticmethod
    @once_differentiable
    def backward(ctx: FunctionCtx, grad: torch.Tensor) -> tuple[torch.Tensor | None, ...]:
        left_gwc, left_concat, right, hypotheses = ctx.saved_tensors
        gwc_channels, concat_channels = left_gwc.shape[1], left_concat.shape[1]
        batch, planes, height, width = hypotheses.shape
        grad = grad.permute(0, 2, 3, 4, 1).contiguous()  # (B, N, H, W, C_volume)
        sampler = _PlaneSampler(right)
        left = _channels_last(left_gwc)
        group_mean = _group_mean(gwc_channels, ctx.groups, right)
        grad_left = torch.zeros_like(left)
        grad_table = torch.zeros_like(sampler.table)
        grad_hypotheses = grad[..., -1].clone()
        for n in range(planes):
            index, weight, inside = sampler.positions(hypotheses[:, n])
            low, high = sampler.taps(index, weight.shape[:-1])
            grad_correlation = (grad[:, n, ..., 2 * concat_channels : -1].reshape(-1, ctx.groups) @ group_mean.t())
            grad_correlation = grad_correlation.view(batch, height, width, gwc_channels)
            grad_left.addcmul_(grad_correlation, torch.lerp(low[..., :gwc_channels], high[..., :gwc_channels], weight))
            grad_concat = grad[:, n, ..., concat_channels : 2 * concat_channels]
            grad_warped = torch.cat((grad_correlation.mul_(left), grad_concat), dim=-1)
            grad_weight = (grad_warped * (high - low)).sum(-1)
            grad_hypotheses[:, n] -= grad_weight * inside
            grad_high = grad_warped * weight
            grad_table.index_add_(0, index + 1, grad_high.view(-1, sampler.channels))
            grad_table.index_add_(0, index, grad_warped.sub_(grad_high).view(-1, sampler.channels))
        grad_right = grad_table.view(batch, height, sampler.padded_width, -1)[:, :, 1 : width + 1].permute(0, 3, 1, 2)
        grad_left_concat = grad[..., :concat_channels].sum(1).permute(0, 3, 1, 2)
        return grad_left.permute(0, 3, 1, 2), grad_left_concat, grad_right, grad_hypotheses, None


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

    The right features are sampled at x − d for every hypothesis d by linear interpolation along
    x (zeros outside the image); gradients reach the hypotheses through the interpolation
    weights. The hypothesis value is an input channel because, unlike the dense volume, plane n
    means a different disparity at every pixel."""
    _check_groups(left_gwc.shape[1], groups)
    if not fast_kernels_for(left_gwc):
        return reference_sampled_volume(left_gwc, right_gwc, left_concat, right_concat, hypotheses, groups)
    right = torch.cat((right_gwc, right_concat), dim=1)
    return _SampledVolume.apply(left_gwc, left_concat, right, hypotheses.contiguous(), groups)


def _group_correlation(left: torch.Tensor, right: torch.Tensor, groups: int) -> torch.Tensor:
    """Mean of ``left · right`` over each group of channels (dim 1)."""
    product = left * right
    return product.view(product.shape[0], groups, -1, *product.shape[2:]).mean(2)


def reference_dense_volume(
    left_gwc: torch.Tensor,
    right_gwc: torch.Tensor,
    left_concat: torch.Tensor,
    right_concat: torch.Tensor,
    num_disparities: int,
    groups: int,
) -> torch.Tensor:
    """:func:`dense_combined_volume` from stock ops: one plane per disparity d, the right features
    shifted right by d (zeros where x < d), the left concatenation features blanked there."""
    _check_groups(left_gwc.shape[1], groups)
    width = left_gwc.shape[-1]
    columns = torch.arange(width, device=left_gwc.device)
    planes = []
    for d in range(num_disparities):
        shift = min(d, width)
        right = torch.cat((right_gwc, right_concat), dim=1)[..., : width - shift]
        right = F.pad(right, (shift, 0))
        observed = (columns >= d).to(left_concat.dtype)
        correlation = _group_correlation(left_gwc, right[:, : left_gwc.shape[1]], groups)
        planes.append(torch.cat((left_concat * observed, right[:, left_gwc.shape[1] :], correlation), dim=1))
    return torch.stack(planes, dim=2)


def reference_sampled_volume(
    left_gwc: torch.Tensor,
    right_gwc: torch.Tensor,
    left_concat: torch.Tensor,
    right_concat: torch.Tensor,
    hypotheses: torch.Tensor,
    groups: int,
) -> torch.Tensor:
    """:func:`sampled_combined_volume` from stock ops with autograd: the right features at x − d
    for every hypothesis, interpolated between the two columns around it (``torch.gather`` on a
    copy with a zero column each side: zeros outside the image), the group-wise correlation, and
    the hypothesis value as the last channel. The same function as ``F.grid_sample`` along each
    row (a test holds it to that), with the same one-sided derivative where a hypothesis lands
    exactly on a pixel, as the fast volume has."""
    _check_groups(left_gwc.shape[1], groups)
    planes, width = hypotheses.shape[1], hypotheses.shape[3]
    right = F.pad(torch.cat((right_gwc, right_concat), dim=1), (1, 1))
    x = torch.arange(width, dtype=hypotheses.dtype, device=hypotheses.device)
    position = (x - hypotheses + 1.0).clamp(0.0, width + 1.0)  # in the padded copy's columns
    base = position.detach().floor().clamp(max=width)
    weight = (position - base).unsqueeze(1).to(right.dtype)
    source = right.unsqueeze(2).expand(-1, -1, planes, -1, -1)
    index = base.long().unsqueeze(1).expand(-1, right.shape[1], -1, -1, -1)
    low, high = torch.gather(source, 4, index), torch.gather(source, 4, index + 1)
    warped = low + weight * (high - low)
    gwc_channels = left_gwc.shape[1]
    correlation = _group_correlation(left_gwc.unsqueeze(2), warped[:, :gwc_channels], groups)
    return torch.cat((left_concat.unsqueeze(2).expand(-1, -1, planes, -1, -1), warped[:, gwc_channels:],
                      correlation, hypotheses.unsqueeze(1).to(right.dtype)), dim=1)
