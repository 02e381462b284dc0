"""Scale-invariant log loss of the monocular depth network over labelled pixels (λ = 0.85).

L = sqrt( (1/n) Σ d_i² − (λ/n²) (Σ d_i)² ),  d_i = log D̂_i − log D_i, over the n labelled pixels.
No ×10 factor (BTS multiplies the loss by 10; that only rescales gradients, which Adam undoes).
"""

from __future__ import annotations

import torch

from ucfnet.models.inputs import check_same_shape

SILOG_LAMBDA = 0.85
#: the radicand is clamped here before the square root: rounding can push it to tiny negatives
RADICAND_FLOOR = 1e-12
#: predictions are floored here before the log so that a stray non-positive value stays finite
LOG_FLOOR = 1e-6


def silog_loss(
    pred_depth: torch.Tensor, target_depth: torch.Tensor, valid: torch.Tensor, lam: float = SILOG_LAMBDA
) -> torch.Tensor:
    """The paper's SILog loss over ``valid`` pixels with finite, positive targets; 0 when none."""
    check_same_shape(pred_depth=pred_depth, target_depth=target_depth, valid=valid)
    labelled = valid.bool() & torch.isfinite(target_depth) & (target_depth > 0)
    if not bool(labelled.any()):
        return pred_depth[labelled].sum()
    d = torch.log(pred_depth[labelled].clamp_min(LOG_FLOOR)) - torch.log(target_depth[labelled])
    radicand = (d * d).mean() - lam * d.mean() ** 2
    return torch.sqrt(radicand.clamp_min(RADICAND_FLOOR))
