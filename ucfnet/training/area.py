"""Training the area-level uncertainty network with the stereo network frozen.

The stereo network runs in eval mode without gradients and gives D̂ and σ; the area network sees
(left, D̂, σ) and learns U_gt = |D_ref − D̂| > δ by binary cross-entropy over the pixels where the
reference disparity D_ref exists. On the source domain D_ref is the ground truth (the paper); on
a target domain it is the pseudo-label (see ``ucfnet.training.stereo.adapt``).
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch
from torch import nn
from torch.utils.data import Dataset

from ucfnet.losses.area import area_bce_loss, area_targets
from ucfnet.training.engine import LossFn, Phase, TrainResult, train
from ucfnet.training.schedules import AreaSchedule, LoopOptions


def area_loss(stereo: nn.Module, delta: float) -> LossFn:
    """BCE of the area network against U_gt from the frozen ``stereo`` network's prediction."""
    max_disp = stereo.config["max_disp"]

    def loss(area: nn.Module, batch: dict[str, Any]) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        left = batch["left"]
        with torch.no_grad():
            out = stereo(left, batch["right"])
        disparity, sigma = out["disparity"].float(), out["uncertainty"].float()
        logits = area(left, disparity, sigma).float()
        target, valid = area_targets(disparity, batch["disparity"].float(), delta, max_disp)
        bce = area_bce_loss(logits, target, valid)
        # the share of reference pixels the stereo network gets wrong: the BCE's positive rate
        error_rate = target[valid].mean() if bool(valid.any()) else bce.detach() * 0
        return bce, {"error_rate": error_rate.detach()}

    return loss


def area_phase(stereo: nn.Module, area: nn.Module, steps: int, lr: float, milestones: tuple[float, ...],
               gamma: float, delta: float, name: str = "area") -> Phase:
    """The phase that trains ``area`` alone (``stereo`` frozen in eval mode by the engine)."""
    return Phase(name=name, steps=steps, lr=lr, network=area, parameters=area.parameters,
                 loss=area_loss(stereo, delta), milestones=milestones, gamma=gamma)


def train_area_net(
    stereo: nn.Module,
    area: nn.Module,
    dataset: Dataset,
    schedule: AreaSchedule,
    options: LoopOptions,
    *,
    checkpoint: str | Path | None = None,
    live_dir: str | Path | None = None,
    meta: Mapping[str, Any] | None = None,
) -> TrainResult:
    """Train ``area`` on ``dataset`` (items with left/right/disparity) with ``stereo`` frozen.

    Paper: 15 epochs, lr 1e-3 halved after epochs 10, 12 and 14 — the schedule's milestones are
    those fractions of ``schedule.steps``. The checkpoint holds both networks.
    """
    phase = area_phase(stereo, area, schedule.steps, schedule.lr, schedule.milestones, schedule.gamma,
                       schedule.delta)
    return train({"stereo": stereo, "area": area}, [phase], dataset, options, checkpoint=checkpoint,
                 live_dir=live_dir, meta=meta, fingerprint={"delta": schedule.delta}, description="area_net")
