"""Area-level uncertainty loss: the ground-truth error mask U_gt and the binary cross-entropy.

U_gt = 1 where |D_gt − D̂| > δ (the paper's δ = 1 pixel), 0 elsewhere, on valid ground-truth
pixels only; the BCE is averaged over those pixels.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from ucfnet.errors import InvalidInputError
from ucfnet.models.inputs import check_same_shape


def area_targets(
    pred_disp: torch.Tensor, gt_disp: torch.Tensor, delta: float = 1.0, max_disp: float | None = None
) -> tuple[torch.Tensor, torch.Tensor]:
    """(U_gt as float 0/1, valid mask) for a predicted and a ground-truth disparity of the same shape.

    Valid ground truth follows the project convention: finite, > 0 and, when given, < ``max_disp``.
    The target is 0 wherever ground truth is invalid. Both outputs are detached from the graph.
    """
    check_same_shape(pred_disp=pred_disp, gt_disp=gt_disp)
    if not delta > 0:
        raise InvalidInputError(f"area_targets delta must be > 0 pixels, got {delta!r}")
    with torch.no_grad():
        valid = torch.isfinite(gt_disp) & (gt_disp > 0)
        if max_disp is not None:
            valid &= gt_disp < max_disp
        error = (torch.where(valid, gt_disp, torch.zeros_like(gt_disp)) - pred_disp).abs()
        target = (valid & (error > delta)).to(pred_disp.dtype)
    return target, valid


def area_bce_loss(logits: torch.Tensor, target: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """Binary cross-entropy of ``logits`` (pre-sigmoid U_area) against ``target``, mean over ``valid``.

    Zero, and still differentiable, when no pixel is valid.
    """
    check_same_shape(logits=logits, target=target, valid=valid)
    valid = valid.bool()
    if not bool(valid.any()):
        return logits[valid].sum()
    return F.binary_cross_entropy_with_logits(logits[valid], target[valid].to(logits.dtype))
