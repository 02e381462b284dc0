"""Stereo loss (paper §3.2.5): smooth-L1 averaged over pixels with valid ground truth, summed
over the network's stage outputs with per-stage weights."""

from __future__ import annotations

from collections.abc import Mapping

import torch

from ucfnet.errors import UCFNetError


class StereoLossError(UCFNetError, ValueError):
    """The stage weights or the tensors given to the stereo loss do not fit together."""


def valid_disparity_mask(target: torch.Tensor, max_disp: float) -> torch.Tensor:
    """Pixels with usable ground truth: finite, > 0 (0 = no label) and < ``max_disp``."""
    return torch.isfinite(target) & (target > 0) & (target < max_disp)


def masked_smooth_l1(prediction: torch.Tensor, target: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean smooth-L1 (β = 1: ½x² below 1, |x| − ½ above) over ``mask``; 0 when the mask is empty.

    Invalid targets are replaced before the subtraction so NaN/inf never enter the graph, and
    the empty case still returns a tensor connected to ``prediction`` (zero gradient, no NaN).
    """
    clean_target = torch.where(mask, target, torch.zeros_like(target))
    error = (prediction - clean_target).abs()
    per_pixel = torch.where(error < 1.0, 0.5 * error.square(), error - 0.5)
    total = (per_pixel * mask).sum()
    return total / mask.sum().clamp_min(1)


def stereo_loss(
    stages: Mapping[str, torch.Tensor],
    target: torch.Tensor,
    weights: Mapping[str, float],
    max_disp: float,
    mask: torch.Tensor | None = None,
) -> torch.Tensor:
    """Σ_stage weight · smooth-L1(stage, target) over valid target pixels.

    Args:
        stages: (B, H, W) predictions by stage name (``UCFNet`` training output ``"stages"``).
        target: (B, H, W) ground truth or pseudo-label disparity; 0, NaN, inf and values
            ≥ ``max_disp`` are ignored.
        weights: ``{stage name: weight}``; only the stages named here contribute (e.g. only
            ``"refined"`` while the refinement module is trained alone).
        max_disp: the network's disparity range.
        mask: optional extra (B, H, W) boolean mask of pixels to use.
    """
    if not weights:
        raise StereoLossError("stereo loss weights are empty; name at least one stage, e.g. {'stage1': 1.0}")
    missing = sorted(set(weights) - set(stages))
    if missing:
        raise StereoLossError(
            f"stereo loss weights name stage(s) {missing} that the network did not output "
            f"(outputs: {sorted(stages)})"
        )
    valid = valid_disparity_mask(target, max_disp)
    if mask is not None:
        if mask.shape != target.shape:
            raise StereoLossError(f"loss mask shape {tuple(mask.shape)} differs from target {tuple(target.shape)}")
        valid = valid & mask.bool()
    loss = None
    for name, weight in weights.items():
        prediction = stages[name]
        if prediction.shape != target.shape:
            raise StereoLossError(
                f"stage {name!r} prediction has shape {tuple(prediction.shape)}, target {tuple(target.shape)}"
            )
        term = float(weight) * masked_smooth_l1(prediction, target, valid)
        loss = term if loss is None else loss + term
    return loss
