"""Typed schedules of every training stage, built from their validated params sections.

The params schema (:mod:`ucfnet.config`) is the one home of every default and every range check;
a schedule only turns a section into optimiser steps. Lengths are in steps: ``epochs_to_steps``
converts the paper's epochs for a given dataset size and global batch. Milestones are fractions of
a phase's length, so the paper's "halve after epochs 10, 12, 14 of 15" scales to any run length.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

from ucfnet.config import AreaNetParams, CommonParams, MonoParams, PretrainParams, RoundParams
from ucfnet.errors import ConfigError

#: the paper's learning-rate decay: "down-scaled by 2" at every milestone
LR_DECAY = 0.5


def milestone_steps(total_steps: int, milestones: Sequence[float]) -> list[int]:
    """Steps (within a phase of ``total_steps``) after which the learning rate decays."""
    return [max(1, round(m * total_steps)) for m in milestones]


def lr_at(step: int, base_lr: float, total_steps: int, milestones: Sequence[float] = (),
          gamma: float = LR_DECAY) -> float:
    """Learning rate of the ``step``-th step (0-based) of a phase: ``base_lr · gamma^k``.

    ``k`` counts the milestones already passed. A pure function of the step, so a resumed run
    needs no scheduler state to continue on the same curve.
    """
    passed = sum(step >= s for s in milestone_steps(total_steps, milestones))
    return base_lr * gamma**passed


def epochs_to_steps(epochs: float, n_items: int, global_batch: int) -> int:
    """Optimiser steps that cover ``epochs`` passes over ``n_items`` at ``global_batch`` items a step."""
    if n_items <= 0:
        raise ConfigError(f"epochs_to_steps: n_items is {n_items}; expected a non-empty dataset")
    if global_batch <= 0:
        raise ConfigError(f"epochs_to_steps: global_batch must be positive, got {global_batch}")
    return math.ceil(epochs * n_items / global_batch)


def _steps(epochs: int, n_items: int, batch_size: int) -> int:
    return epochs_to_steps(epochs, n_items, batch_size) if epochs else 0


@dataclass(frozen=True)
class LoopOptions:
    """How to run a training loop (independent of which stage it trains).

    ``batch_size`` is per process: under ``torchrun`` the global batch is ``batch_size × world``.
    """

    seed: int = 0
    batch_size: int = 1
    device: str = "auto"
    amp: bool = False
    checkpoint_every: int = 100
    num_workers: int = 0
    deterministic: bool = True
    progress: bool = True

    @classmethod
    def from_params(cls, common: CommonParams, batch_size: int, checkpoint_every: int = 100,
                    num_workers: int = 0) -> LoopOptions:
        """The training-loop options of a stage from the common params.

        ``batch_size`` in params is the global batch: under ``torchrun`` each of the ``WORLD_SIZE``
        processes takes ``batch_size / WORLD_SIZE`` items a step.
        """
        world = int(os.environ.get("WORLD_SIZE", "1"))
        if batch_size % world:
            raise ConfigError(f"batch_size {batch_size} (the global batch) is not divisible by the {world} "
                              "processes torchrun started; pick a multiple of WORLD_SIZE")
        return cls(seed=common.seed, batch_size=batch_size // world, device=common.device,
                   amp=common.mixed_precision, checkpoint_every=checkpoint_every, num_workers=num_workers)


@dataclass(frozen=True)
class PretrainSchedule:
    """Source-domain pre-training: switch training (ReLU then Mish), then the refinement alone.

    Paper: 20 epochs ReLU + 15 epochs Mish (the whole network but the refinement), then 20 epochs
    of the refinement module with the trunk frozen at lr 1e-4.
    """

    relu_steps: int
    mish_steps: int
    refine_steps: int
    lr: float
    refine_lr: float
    stage_weights: Mapping[str, float]
    #: the Mish phase's decay points, fractions of it (not the paper's: it states its halving for the area net)
    mish_milestones: tuple[float, ...] = ()
    gamma: float = LR_DECAY

    @classmethod
    def from_params(cls, section: PretrainParams, n_items: int, *, refinement: bool) -> PretrainSchedule:
        return cls(
            relu_steps=_steps(section.relu_epochs, n_items, section.batch_size),
            mish_steps=_steps(section.mish_epochs, n_items, section.batch_size),
            refine_steps=_steps(section.refine_epochs, n_items, section.batch_size) if refinement else 0,
            lr=section.lr, refine_lr=section.refine_lr, stage_weights=dict(section.loss_weights),
            mish_milestones=tuple(section.mish_milestones),
        )


@dataclass(frozen=True)
class AreaSchedule:
    """The area-level network alone, stereo network frozen (paper: 15 epochs, lr 1e-3, halved at 10/12/14)."""

    steps: int
    lr: float
    milestones: tuple[float, ...]
    delta: float
    gamma: float = LR_DECAY

    @classmethod
    def from_params(cls, section: AreaNetParams, n_items: int) -> AreaSchedule:
        return cls(steps=epochs_to_steps(section.epochs, n_items, section.batch_size), lr=section.lr,
                   milestones=tuple(section.milestones), delta=section.delta)


@dataclass(frozen=True)
class AdaptSchedule:
    """Adaptation on pseudo-labels: trunk (refinement frozen), refinement alone, then the area net.

    Paper: 50 epochs at lr 1e-3, 50 epochs at 1e-4; the area-level network is re-trained with the
    area schedule so the next round filters with an adapted area net. ``area_steps = 0`` skips it.
    """

    trunk_steps: int
    refine_steps: int
    area_steps: int
    trunk_lr: float
    refine_lr: float
    area_lr: float
    area_milestones: tuple[float, ...]
    delta: float
    stage_weights: Mapping[str, float]
    gamma: float = LR_DECAY
    batch_norm_frozen: bool = False
    l2sp: float = 0.0
    trunk_part: str = "all"
    ema_agreement_px: float | None = None
    ema_decay: float = 0.99

    @classmethod
    def from_params(cls, section: RoundParams, n_items: int, *, area_net: AreaNetParams,
                    stage_weights: Mapping[str, float], refinement: bool, has_area: bool) -> AdaptSchedule:
        return cls(
            trunk_steps=_steps(section.epochs, n_items, section.batch_size),
            refine_steps=_steps(section.refine_epochs, n_items, section.batch_size) if refinement else 0,
            area_steps=_steps(section.area_epochs, n_items, section.batch_size) if has_area else 0,
            trunk_lr=section.lr, refine_lr=section.refine_lr, area_lr=section.area_lr,
            area_milestones=tuple(area_net.milestones), delta=area_net.delta, stage_weights=dict(stage_weights),
            batch_norm_frozen=section.batch_norm == "frozen", l2sp=section.l2sp, trunk_part=section.trunk,
            ema_agreement_px=section.ema_agreement_px, ema_decay=section.ema_decay,
        )


@dataclass(frozen=True)
class MonoSchedule:
    """Monocular depth training with the SILog loss (λ = 0.85) on depth targets."""

    steps: int
    lr: float
    silog_lambda: float
    milestones: tuple[float, ...] = ()
    gamma: float = LR_DECAY

    @classmethod
    def from_params(cls, section: MonoParams, n_items: int) -> MonoSchedule:
        return cls(steps=epochs_to_steps(section.epochs, n_items, section.batch_size), lr=section.lr,
                   silog_lambda=section.silog_lambda)
