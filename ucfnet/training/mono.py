"""Monocular depth training on depth targets (pseudo-label or ground-truth disparities → f·B/d), SILog loss."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch
from torch import nn
from torch.utils.data import Dataset

from ucfnet.errors import DatasetError
from ucfnet.losses.mono import silog_loss
from ucfnet.mono.depth import disparity_to_depth
from ucfnet.training.engine import LossFn, Phase, TrainResult, train
from ucfnet.training.schedules import LoopOptions, MonoSchedule


class DepthTargets(Dataset):
    """Stereo training items (left, disparity, pair_id) as monocular items (image, depth, pair_id).

    ``focal_baseline`` maps each pair id to f·B (focal length in pixels × baseline), so depth is in
    the baseline's unit; disparity 0 (no label) stays depth 0 (no target).
    """

    def __init__(self, stereo_items: Dataset, focal_baseline: Mapping[str, float]) -> None:
        self.items = stereo_items
        self.focal_baseline = dict(focal_baseline)

    def __len__(self) -> int:
        return len(self.items)  # type: ignore[arg-type]

    def set_epoch(self, epoch: int) -> None:
        if hasattr(self.items, "set_epoch"):
            self.items.set_epoch(epoch)

    def __getitem__(self, index: int) -> dict[str, Any]:
        item = self.items[index]
        pair_id = item["pair_id"]
        if pair_id not in self.focal_baseline:
            raise DatasetError(f"pair {pair_id!r} has no calibration (f·B) for depth targets; "
                               "expected a calib.txt or an explicit focal length and baseline")
        depth = disparity_to_depth(torch.as_tensor(item["disparity"]), self.focal_baseline[pair_id], 1.0)
        return {"image": item["left"], "depth": depth, "pair_id": pair_id}


def mono_loss(max_depth: float, lam: float) -> LossFn:
    """SILog over pixels with a depth target inside the network's range (0, max_depth]."""

    def loss(net: nn.Module, batch: dict[str, Any]) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        target = batch["depth"].float()
        valid = (target > 0) & (target <= max_depth)
        pred = net(batch["image"]).float()
        value = silog_loss(pred, target, valid, lam=lam)
        return value, {"labelled_fraction": valid.float().mean()}

    return loss


def train_mono(
    mono: nn.Module,
    dataset: Dataset,
    schedule: MonoSchedule,
    options: LoopOptions,
    *,
    checkpoint: str | Path | None = None,
    live_dir: str | Path | None = None,
    meta: Mapping[str, Any] | None = None,
) -> TrainResult:
    """Train ``mono`` (``MonoDepthNet``) on ``dataset`` items with ``image`` and ``depth`` (0 = none)."""
    phase = Phase(name="mono", steps=schedule.steps, lr=schedule.lr, network=mono,
                  parameters=mono.parameters, loss=mono_loss(mono.config["max_depth"], schedule.silog_lambda),
                  milestones=schedule.milestones, gamma=schedule.gamma)
    return train({"mono": mono}, [phase], dataset, options, checkpoint=checkpoint, live_dir=live_dir,
                 meta=meta, fingerprint={"silog_lambda": schedule.silog_lambda}, description="mono")
