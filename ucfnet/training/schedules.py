"""Typed schedules of every training stage, and the learning-rate milestones.

Lengths are in optimiser steps; ``epochs_to_steps`` converts the paper's epochs for a given
dataset size and global batch. Milestones are fractions of a phase's length, so the paper's
"halve after epochs 10, 12, 14 of 15" scales to any run length.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from types import MappingProxyType

from ucfnet.errors import ConfigError

#: The area-level network's decay points (paper: 15 epochs, halved after 10, 12 and 14).
AREA_MILESTONES: tuple[float, ...] = (10 / 15, 12 / 15, 14 / 15)
#: Cascade stage weights, coarse to fine (the CFNet code's 0.5 / 0.7 / 1.0; the paper gives none).
DEFAULT_STAGE_WEIGHTS: Mapping[str, float] = MappingProxyType({"stage3": 0.5, "stage2": 0.7, "stage1": 1.0})
#: The refinement module alone is supervised on its own output.
REFINED_WEIGHTS: Mapping[str, float] = MappingProxyType({"refined": 1.0})
STAGE_NAMES = ("stage3", "stage2", "stage1", "refined")


def _check(condition: bool, name: str, expected: str, value: object) -> None:
    if not condition:
        raise ConfigError(f"training schedule: {name} must be {expected}, got {value!r}")


def _check_lr(name: str, value: float) -> None:
    _check(isinstance(value, (int, float)) and math.isfinite(value) and value > 0, name, "a positive number",
           value)


def _check_steps(name: str, value: int, allow_zero: bool = True) -> None:
    low = 0 if allow_zero else 1
    _check(isinstance(value, int) and not isinstance(value, bool) and value >= low, name,
           f"an integer >= {low}", value)


def _check_milestones(name: str, values: Sequence[float]) -> None:
    ok = all(isinstance(v, (int, float)) and 0 < v < 1 for v in values) and list(values) == sorted(values)
    _check(ok, name, "increasing fractions of the phase in (0, 1)", tuple(values))


def _check_crop(crop_hw: Sequence[int]) -> None:
    ok = len(crop_hw) == 2 and all(isinstance(v, int) and v > 0 for v in crop_hw)
    _check(ok, "crop_hw", "two positive integers (height, width)", tuple(crop_hw))


def _check_weights(name: str, weights: Mapping[str, float]) -> None:
    ok = bool(weights) and all(k in STAGE_NAMES and float(v) >= 0 for k, v in weights.items())
    _check(ok, name, f"a non-empty map from {STAGE_NAMES} to weights >= 0", dict(weights))


def milestone_steps(total_steps: int, milestones: Sequence[float]) -> list[int]:
    """Steps (within a phase of ``total_steps``) after which the learning rate decays."""
    return [max(1, round(m * total_steps)) for m in milestones]


def lr_at(step: int, base_lr: float, total_steps: int, milestones: Sequence[float] = (),
          gamma: float = 0.5) -> float:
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

    def __post_init__(self) -> None:
        _check(isinstance(self.seed, int) and self.seed >= 0, "seed", "an integer >= 0", self.seed)
        _check_steps("batch_size", self.batch_size, allow_zero=False)
        _check_steps("checkpoint_every", self.checkpoint_every, allow_zero=False)
        _check_steps("num_workers", self.num_workers)


@dataclass(frozen=True)
class PretrainSchedule:
    """Source-domain pre-training: switch training (ReLU then Mish), then the refinement alone.

    Paper: 20 epochs ReLU + 15 epochs Mish (the whole network but the refinement), then 20 epochs
    of the refinement module with the trunk frozen at lr 1e-4.
    """

    relu_steps: int
    mish_steps: int
    refine_steps: int
    lr: float = 1e-3
    refine_lr: float = 1e-4
    milestones: tuple[float, ...] = ()
    gamma: float = 0.5
    crop_hw: tuple[int, int] = (256, 512)
    augment: bool = True
    stage_weights: Mapping[str, float] = field(default_factory=lambda: dict(DEFAULT_STAGE_WEIGHTS))

    def __post_init__(self) -> None:
        for name in ("relu_steps", "mish_steps", "refine_steps"):
            _check_steps(name, getattr(self, name))
        _check(self.relu_steps + self.mish_steps + self.refine_steps > 0, "relu_steps + mish_steps + "
               "refine_steps", "positive", self.relu_steps + self.mish_steps + self.refine_steps)
        _check_lr("lr", self.lr)
        _check_lr("refine_lr", self.refine_lr)
        _check_milestones("milestones", self.milestones)
        _check(0 < self.gamma <= 1, "gamma", "in (0, 1]", self.gamma)
        _check_crop(self.crop_hw)
        _check_weights("stage_weights", self.stage_weights)


@dataclass(frozen=True)
class AreaSchedule:
    """The area-level network alone, stereo network frozen (paper: 15 epochs, lr 1e-3, halved at 10/12/14)."""

    steps: int
    lr: float = 1e-3
    milestones: tuple[float, ...] = AREA_MILESTONES
    gamma: float = 0.5
    delta: float = 1.0
    crop_hw: tuple[int, int] = (256, 512)
    augment: bool = True

    def __post_init__(self) -> None:
        _check_steps("steps", self.steps, allow_zero=False)
        _check_lr("lr", self.lr)
        _check_milestones("milestones", self.milestones)
        _check(0 < self.gamma <= 1, "gamma", "in (0, 1]", self.gamma)
        _check(self.delta > 0, "delta", "positive (pixels)", self.delta)
        _check_crop(self.crop_hw)


@dataclass(frozen=True)
class AdaptSchedule:
    """Adaptation on pseudo-labels: trunk (refinement frozen), refinement alone, then the area net.

    Paper: 50 epochs at lr 1e-3, 50 epochs at 1e-4; the area-level network is re-trained with the
    area schedule so the next round filters with an adapted area net. ``area_steps = 0`` skips it.
    """

    trunk_steps: int
    refine_steps: int
    area_steps: int
    trunk_lr: float = 1e-3
    refine_lr: float = 1e-4
    area_lr: float = 1e-3
    area_milestones: tuple[float, ...] = AREA_MILESTONES
    gamma: float = 0.5
    delta: float = 1.0
    crop_hw: tuple[int, int] = (256, 512)
    augment: bool = True
    stage_weights: Mapping[str, float] = field(default_factory=lambda: dict(DEFAULT_STAGE_WEIGHTS))

    def __post_init__(self) -> None:
        for name in ("trunk_steps", "refine_steps", "area_steps"):
            _check_steps(name, getattr(self, name))
        _check(self.trunk_steps + self.refine_steps + self.area_steps > 0, "trunk_steps + refine_steps + "
               "area_steps", "positive", self.trunk_steps + self.refine_steps + self.area_steps)
        for name in ("trunk_lr", "refine_lr", "area_lr"):
            _check_lr(name, getattr(self, name))
        _check_milestones("area_milestones", self.area_milestones)
        _check(0 < self.gamma <= 1, "gamma", "in (0, 1]", self.gamma)
        _check(self.delta > 0, "delta", "positive (pixels)", self.delta)
        _check_crop(self.crop_hw)
        _check_weights("stage_weights", self.stage_weights)


@dataclass(frozen=True)
class MonoSchedule:
    """Monocular depth training with the SILog loss (λ = 0.85) on depth targets."""

    steps: int
    lr: float = 1e-4
    milestones: tuple[float, ...] = ()
    gamma: float = 0.5
    silog_lambda: float = 0.85
    crop_hw: tuple[int, int] = (256, 512)
    augment: bool = True

    def __post_init__(self) -> None:
        _check_steps("steps", self.steps, allow_zero=False)
        _check_lr("lr", self.lr)
        _check_milestones("milestones", self.milestones)
        _check(0 < self.gamma <= 1, "gamma", "in (0, 1]", self.gamma)
        _check(0 <= self.silog_lambda <= 1, "silog_lambda", "in [0, 1]", self.silog_lambda)
        _check_crop(self.crop_hw)
