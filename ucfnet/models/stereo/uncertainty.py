"""Pixel-level uncertainty (paper §3.2.3): soft-argmin disparity and the variance of the
disparity probability distribution, ``U = Σ_d (d − d̂)² σ(−c)_d``, and the read-outs of σ = √U
that the network reports as its pixel-level uncertainty.

Read-outs (``UCFNet(pixel_uncertainty=…)``; paper Eq. 7 writes √U without naming a stage):

* ``final_stage``: σ of the 1/2 stage, the last one, in full-resolution pixels (this project's
  reading of the paper, and ``params/paper.yaml``'s);
* ``cascade``: the sum of the three stages' σ (1/8, 1/4, 1/2), each in full-resolution pixels. The
  1/2 stage searches only its 12 planes around the 1/4 estimate, so a pixel whose coarse estimate
  is grossly wrong can still be sharply unimodal there; the coarser stages' spread keeps it
  (not in the paper; measured in docs/results.md).
"""

from __future__ import annotations

import torch

PIXEL_UNCERTAINTIES = ("final_stage", "cascade")


def soft_argmin_and_uncertainty(cost: torch.Tensor, hypotheses: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Soft-argmin disparity and pixel-level uncertainty of a 1-channel cost volume.

    Args:
        cost: (B, D, H, W) matching cost; lower cost = more likely (probabilities are softmax(−cost)).
        hypotheses: the disparity of every plane, broadcastable to (B, D, H, W): a (D,) vector
            reshaped to (1, D, 1, 1) for a dense volume, or per-pixel (B, D, H, W) for a cascade stage.

    Returns:
        ``(disparity, U)``, both (B, H, W): d̂ = Σ d p_d and U = Σ (d − d̂)² p_d ≥ 0 (a variance,
        in squared units of ``hypotheses``; σ = √U).
    """
    if cost.dim() != 4:
        raise ValueError(f"cost must be (B, D, H, W), got shape {tuple(cost.shape)}")
    probability = torch.softmax(-cost, dim=1)
    disparity = (probability * hypotheses).sum(dim=1)
    # Centred second moment (not E[d²] − d̂², which cancels badly for large d in float32).
    uncertainty = (probability * (hypotheses - disparity.unsqueeze(1)).square()).sum(dim=1)
    return disparity, uncertainty.clamp_min(0.0)
