"""Exponential moving averages of a network's weights: the campaign's shipped EMA, and the EMA teacher
of a round (``rounds.rK.ema_agreement_px``).

The EMA teacher follows DKT-Stereo (Zhang et al., CVPR 2024, "Robust Synthetic-to-Real Transfer for
Stereo Matching"): beside the frozen start model whose predictions are the round's pseudo-labels, a
second teacher averages the student's weights step by step. Where the two disagree by more than
``agreement_px`` on a crop, the pixel's pseudo-label is dropped from the loss for that step, so the
student is not pulled toward a label its own slower-moving average has left behind. DKT fine-tunes
on ground truth and also ensembles the EMA's prediction into it; here there is no ground truth on the
target, so only the filter is kept (a documented reading: DKT's training code is not public). Source
crops (``source_fraction``) keep their ground truth unfiltered.
"""

from __future__ import annotations

import copy
from collections.abc import Mapping
from typing import Any

import torch
from torch import nn

from ucfnet.errors import CheckpointError
from ucfnet.training.engine import LossFn


@torch.no_grad()
def average_into(state: Mapping[str, torch.Tensor], model: nn.Module, decay: float) -> None:
    """Move the floating-point tensors of ``state`` toward ``model``'s (``decay`` of the old value
    kept); copy its integer buffers."""
    current = model.state_dict()
    floats = [key for key, value in current.items() if value.dtype.is_floating_point]
    torch._foreach_lerp_([state[key] for key in floats], [current[key].detach() for key in floats], 1.0 - decay)
    for key, value in current.items():
        if not value.dtype.is_floating_point:
            state[key].copy_(value)


class Ema:
    """An exponential moving average of a network's state, kept in copies of its tensors."""

    def __init__(self, model: nn.Module, decay: float) -> None:
        self.decay = decay
        self.state = {k: v.detach().clone() for k, v in model.state_dict().items()}

    def update(self, model: nn.Module) -> None:
        """Move the average toward ``model``'s current state (integer buffers are copied)."""
        average_into(self.state, model, self.decay)


class EmaTeacher:
    """The EMA of a round's student, and the filter that keeps a pseudo-label only where it agrees."""

    def __init__(self, student: nn.Module, decay: float, agreement_px: float) -> None:
        self.student, self.agreement_px = student, float(agreement_px)
        self.decay = decay
        self.network = copy.deepcopy(student).eval().requires_grad_(False)

    def update(self) -> None:
        """One step of the average toward the student (run after each optimiser step): the average
        lives in the teacher network's own tensors, wherever the engine has moved it."""
        average_into(self.network.state_dict(), self.student, self.decay)

    def state_dict(self) -> dict[str, torch.Tensor]:
        return {key: value.detach().cpu().clone() for key, value in self.network.state_dict().items()}

    def load_state_dict(self, state: Mapping[str, torch.Tensor] | None) -> None:
        if state is None or set(state) != set(self.network.state_dict()):
            raise CheckpointError("the resume checkpoint holds no EMA teacher of this network; delete it to "
                                  "start the round afresh")
        with torch.no_grad():
            for key, value in self.network.state_dict().items():
                value.copy_(state[key])

    @torch.no_grad()
    def agreeing(self, batch: dict[str, Any]) -> tuple[torch.Tensor, torch.Tensor]:
        """The batch's reference disparities with each pseudo-label the EMA disagrees with set to 0 (no
        label), and the fraction of the batch's pseudo-labelled pixels kept."""
        target = batch["disparity"]
        self.network.to(target.device).eval()  # the engine moves the student to the device, not its average
        prediction = self.network(batch["left"], batch["right"])["disparity"].to(target.dtype)
        pseudo = batch["pseudo_label"].view(-1, *([1] * (target.dim() - 1))).to(torch.bool)
        labelled = (target > 0) & pseudo
        disagree = labelled & ((prediction - target).abs() > self.agreement_px)
        kept = 1.0 - disagree.sum() / labelled.sum().clamp(min=1)
        return torch.where(disagree, torch.zeros_like(target), target), kept.float()

    def filtered(self, loss: LossFn) -> LossFn:
        """``loss`` over the pseudo-labels the EMA agrees with; logs the kept fraction as ``ema_kept``."""

        def agreed(net: nn.Module, batch: dict[str, Any]) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
            target, kept = self.agreeing(batch)
            total, parts = loss(net, {**batch, "disparity": target})
            return total, {**parts, "ema_kept": kept}

        return agreed
