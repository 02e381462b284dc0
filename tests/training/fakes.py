"""Tiny stand-ins for the training-engine tests, and a command-line training run for subprocess tests.

``python tests/training/fakes.py --checkpoint C --out W ...`` trains ``TinyNet`` for a few
steps (two phases, dropout, an LR milestone, an epoch-dependent augmentation) and writes the final
state dict to ``W``. The resume test SIGKILLs it; the distributed test runs it under torchrun.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np
import torch
from torch import nn
from torch.utils.data import Dataset

from ucfnet.training.engine import Phase, TrainResult, train
from ucfnet.training.schedules import LoopOptions


class TinyNet(nn.Module):
    """Two convolutions with dropout between them (dropout makes step seeding matter)."""

    def __init__(self, channels: int = 4, dropout: float = 0.2) -> None:
        super().__init__()
        self.config = {"channels": channels, "dropout": dropout}
        self.conv1 = nn.Conv2d(3, channels, 3, padding=1)
        self.drop = nn.Dropout(dropout)
        self.conv2 = nn.Conv2d(channels, 1, 3, padding=1)

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        return self.conv2(self.drop(torch.relu(self.conv1(image))))[:, 0]


class TinyData(Dataset):
    """Random images whose content and "augmentation" depend only on (seed, epoch, index)."""

    def __init__(self, n: int = 5, size: int = 8, seed: int = 0, sleep: float = 0.0) -> None:
        self.n, self.size, self.seed, self.sleep = n, size, seed, sleep
        self.epoch = 0
        self.seen_epochs: list[tuple[int, int]] = []

    def __len__(self) -> int:
        return self.n

    def set_epoch(self, epoch: int) -> None:
        self.epoch = epoch

    def __getitem__(self, index: int) -> dict[str, object]:
        if self.sleep:
            time.sleep(self.sleep)
        self.seen_epochs.append((self.epoch, index))
        base = np.random.default_rng([self.seed, index]).random((3, self.size, self.size), dtype=np.float32)
        jitter = np.random.default_rng([self.seed, self.epoch, index]).uniform(0.9, 1.1)
        image = torch.from_numpy(base * np.float32(jitter))
        return {"image": image, "depth": image.mean(0) * 2.0 + 0.5, "pair_id": f"p{index}"}


def l2_loss(net: nn.Module, batch: dict) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    error = net(batch["image"]) - batch["depth"]
    loss = (error**2).mean()
    return loss, {"abs": error.abs().mean().detach()}


def tiny_phases(net: TinyNet, steps_a: int, steps_b: int) -> list[Phase]:
    """Phase "a": the whole net with an LR halving at half-way; phase "b": the last layer alone."""
    return [
        Phase(name="a", steps=steps_a, lr=1e-2, network=net, parameters=net.parameters, loss=l2_loss,
              milestones=(0.5,)),
        Phase(name="b", steps=steps_b, lr=5e-3, network=net, parameters=net.conv2.parameters, loss=l2_loss),
    ]


def run_tiny(checkpoint: Path | None, live_dir: Path | None, steps_a: int = 6, steps_b: int = 4,
             batch: int = 2, items: int = 5, seed: int = 3, every: int = 2, sleep: float = 0.0,
             dropout: float = 0.2, workers: int = 0) -> tuple[TinyNet, TrainResult]:
    torch.manual_seed(1234)  # the initial weights: the same in every process
    net = TinyNet(dropout=dropout)
    options = LoopOptions(seed=seed, batch_size=batch, device="cpu", checkpoint_every=every, progress=False,
                          num_workers=workers)
    result = train({"mono": net}, tiny_phases(net, steps_a, steps_b), TinyData(items, seed=seed, sleep=sleep),
                   options, checkpoint=checkpoint, live_dir=live_dir, description="tiny")
    return net, result


def main(argv: list[str]) -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--checkpoint", type=Path)
    parser.add_argument("--live", type=Path)
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--steps-a", type=int, default=6)
    parser.add_argument("--steps-b", type=int, default=4)
    parser.add_argument("--batch", type=int, default=2)
    parser.add_argument("--items", type=int, default=5)
    parser.add_argument("--every", type=int, default=2)
    parser.add_argument("--sleep", type=float, default=0.0)
    parser.add_argument("--dropout", type=float, default=0.2)
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    net, result = run_tiny(args.checkpoint, args.live, args.steps_a, args.steps_b, args.batch, args.items,
                           every=args.every, sleep=args.sleep, dropout=args.dropout)
    if int(os.environ.get("RANK", "0")) == 0:  # under torchrun only rank 0 reports
        torch.save({"state": net.state_dict(), "losses": result.losses, "step": result.global_step,
                    "resumed_from": result.resumed_from}, args.out)


if __name__ == "__main__":
    main(sys.argv[1:])
