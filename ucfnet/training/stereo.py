"""Stereo training: source-domain pre-training and adaptation on pseudo-labels.

What is trained when (the paper's implementation details):

* ``pretrain``: phase ``relu`` then ``mish`` (switch training) train the trunk — everything but the
  refinement module — on the cascade stages' smooth-L1; phase ``refine`` trains the refinement
  module alone (trunk frozen, batch-norm statistics included) on the refined output at lr 1e-4.
* ``adapt``: phase ``trunk`` trains the trunk with the refinement frozen on the pseudo-labels
  (lr 1e-3), phase ``refine`` the refinement alone (lr 1e-4), phase ``area`` re-trains the
  area-level network on the target domain with the adapted stereo network frozen, its target
  being U_gt = |label − D̂| > δ on labelled pixels (there is no ground truth on the target), so
  the next round predicts and filters with all three adapted. Beyond the paper, against
  forgetting: every batch norm's statistics frozen, L2-SP (Li et al., ICML 2018), a penalty
  ``l2sp · Σ ||w − w_start||²`` over the phase's parameters, w_start the round's start weights, and
  a trunk phase that trains only a part of the trunk (the feature extractor, or all after it). Beyond
  the paper too, DKT-Stereo's EMA teacher: the pseudo-labels its average of the student disagrees with
  are dropped step by step (:mod:`ucfnet.training.ema`).

The smooth-L1 is averaged over the pixels that carry a reference disparity: the ground truth on
the source, the pseudo-label on the target (0 = no label, never supervised).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from types import MappingProxyType
from typing import Any, get_args

import torch
from torch import nn
from torch.utils.data import Dataset

from ucfnet.config import RoundAugment, RoundParams
from ucfnet.data.campaign_augment import GeneralisingAugment
from ucfnet.data.mixing import SourceMixedDataset
from ucfnet.data.pairs import StereoPair
from ucfnet.data.torch_datasets import StereoTrainDataset
from ucfnet.errors import ConfigError, DatasetError
from ucfnet.losses.stereo import stereo_loss
from ucfnet.training.area import area_phase
from ucfnet.training.ema import EmaTeacher
from ucfnet.training.engine import LossFn, Phase, TrainResult, train
from ucfnet.training.schedules import AdaptSchedule, LoopOptions, PretrainSchedule

#: the refinement module alone is supervised on its own output
REFINED_WEIGHTS: Mapping[str, float] = MappingProxyType({"refined": 1.0})


def stereo_dataset(pairs: Sequence[StereoPair], crop_hw: tuple[int, int], *, augment: bool, seed: int,
                   label_paths: Mapping[str, Path] | None = None, sampling: str = "pair",
                   augmentation: str = "paper") -> StereoTrainDataset:
    """The training items of a stage: random crops, the paper's augmentation (``augmentation``
    ``strong``: the campaign's), GT or pseudo-labels, one crop per pair an epoch or crops shared
    out by pixel count (``sampling``: ucfnet.data.sampling)."""
    if label_paths is not None and not pairs:
        raise DatasetError("adaptation: no pair has a usable pseudo-label (every label was empty or "
                           "missing); expected at least one labelled pair")
    if augmentation not in get_args(RoundAugment):
        raise ConfigError(f"augmentation {augmentation!r}: expected one of {', '.join(get_args(RoundAugment))}")
    return StereoTrainDataset(pairs, crop_hw, augment=augment, seed=seed, label_paths=label_paths, sampling=sampling,
                              augmentation=GeneralisingAugment() if augmentation == "strong" else None)


def round_dataset(round_params: RoundParams, pairs: Sequence[StereoPair], labels: Mapping[str, Path], *,
                  source_pairs: Sequence[StereoPair], seed: int) -> StereoTrainDataset | SourceMixedDataset:
    """A round's training items: its labelled target pairs, with crops of ``source_pairs`` (their ground
    truth) mixed in at ``source_fraction`` of each epoch (none at 0)."""
    target = stereo_dataset(pairs, round_params.crop, augment=True, seed=seed, label_paths=labels,
                            sampling=round_params.sampling, augmentation=round_params.augment)
    if round_params.source_fraction == 0:
        return target
    source = stereo_dataset(source_pairs, round_params.crop, augment=True, seed=seed,
                            augmentation=round_params.augment)
    return SourceMixedDataset(target, source, round_params.source_fraction, seed)


def stage_loss(weights: Mapping[str, float], max_disp: int) -> LossFn:
    """Weighted smooth-L1 of the training-mode stage outputs over pixels with a reference disparity."""
    weights = dict(weights)

    def loss(net: nn.Module, batch: dict[str, Any]) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        stages = net(batch["left"], batch["right"])["stages"]
        target = batch["disparity"].float()
        # one term per stage, so each stage's loss can be logged on its own
        parts = {name: stereo_loss({name: stages[name].float()}, target, {name: 1.0}, max_disp)
                 for name in weights}
        total = sum(weights[name] * part for name, part in parts.items())
        return total, {name: part.detach() for name, part in parts.items()}

    return loss


def anchored_loss(loss: LossFn, parameters: Iterable[nn.Parameter], weight: float) -> LossFn:
    """``loss`` plus L2-SP: ``weight · Σ ||p − p_now||²`` over ``parameters``, anchored at their values
    now (the start of the run: a resumed run restores its state into the same tensors later)."""
    if weight <= 0:
        return loss
    anchors = [(p, p.detach().clone()) for p in parameters]

    def penalised(net: nn.Module, batch: dict[str, Any]) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        total, parts = loss(net, batch)
        penalty = sum(((p - anchor.to(p.device)) ** 2).sum() for p, anchor in anchors)
        return total + weight * penalty, {**parts, "l2sp": penalty.detach()}

    return penalised


def _trunk_phase(name: str, model: nn.Module, steps: int, lr: float, weights: Mapping[str, float],
                 milestones: tuple[float, ...], gamma: float, activation: str | None = None,
                 l2sp: float = 0.0, batch_norm_frozen: bool = False, part: str = "all",
                 teacher: EmaTeacher | None = None) -> Phase:
    prepare = (lambda: model.set_activation(activation)) if activation else None
    trunk_weights = {k: v for k, v in weights.items() if k != "refined"}
    if not trunk_weights:
        raise ConfigError("stage_weights: the trunk phases need a weight for stage3, stage2 or stage1")
    loss = anchored_loss(stage_loss(trunk_weights, model.config["max_disp"]), model.trunk_parameters(part), l2sp)
    return Phase(name=name, steps=steps, lr=lr, network=model, parameters=lambda: model.trunk_parameters(part),
                 loss=teacher.filtered(loss) if teacher else loss, milestones=milestones, gamma=gamma,
                 prepare=prepare, batch_norm_frozen=batch_norm_frozen, after_step=teacher.update if teacher else None)


def _refine_phase(model: nn.Module, steps: int, lr: float, milestones: tuple[float, ...], gamma: float,
                  activation: str | None, l2sp: float = 0.0, batch_norm_frozen: bool = False,
                  teacher: EmaTeacher | None = None) -> Phase:
    if steps > 0 and not model.config.get("refinement", True):
        raise ConfigError("refine_steps > 0 but the stereo network was built with refinement=False; "
                          "set refine_steps to 0 or build it with the refinement module")
    prepare = (lambda: model.set_activation(activation)) if activation else None
    loss = anchored_loss(stage_loss(REFINED_WEIGHTS, model.config["max_disp"]), model.refinement_parameters(),
                         l2sp)
    return Phase(name="refine", steps=steps, lr=lr, network=model, parameters=model.refinement_parameters,
                 loss=teacher.filtered(loss) if teacher else loss, milestones=milestones, gamma=gamma,
                 prepare=prepare, batch_norm_frozen=batch_norm_frozen, after_step=teacher.update if teacher else None)


def pretrain(
    model: nn.Module,
    dataset: Dataset,
    schedule: PretrainSchedule,
    options: LoopOptions,
    *,
    checkpoint: str | Path | None = None,
    live_dir: str | Path | None = None,
    meta: Mapping[str, Any] | None = None,
) -> TrainResult:
    """Pre-train ``model`` (``UCFNet``) on source items with ground truth: ReLU, Mish, refinement."""
    final_activation = "mish" if schedule.mish_steps else ("relu" if schedule.relu_steps else None)
    phases = [
        _trunk_phase("relu", model, schedule.relu_steps, schedule.lr, schedule.stage_weights, (),
                     schedule.gamma, "relu"),
        _trunk_phase("mish", model, schedule.mish_steps, schedule.lr, schedule.stage_weights,
                     schedule.mish_milestones, schedule.gamma, "mish"),
        _refine_phase(model, schedule.refine_steps, schedule.refine_lr, (), schedule.gamma, final_activation),
    ]
    return train({"stereo": model}, phases, dataset, options, checkpoint=checkpoint, live_dir=live_dir,
                 meta=meta, fingerprint={"stage_weights": dict(schedule.stage_weights)},
                 description="pretrain")


def adapt(
    model: nn.Module,
    area: nn.Module | None,
    dataset: Dataset,
    schedule: AdaptSchedule,
    options: LoopOptions,
    *,
    checkpoint: str | Path | None = None,
    live_dir: str | Path | None = None,
    meta: Mapping[str, Any] | None = None,
) -> TrainResult:
    """Adapt ``model`` (and re-train ``area``) on pseudo-labelled target items (disparity 0 = no label).

    The activation is left as it is (Mish after pre-training). With ``area`` None or
    ``schedule.area_steps == 0`` the area phase is skipped.
    """
    if len(dataset) == 0:  # type: ignore[arg-type]
        raise DatasetError("adaptation: the pseudo-label dataset is empty; expected labelled pairs")
    if schedule.area_steps > 0 and area is None:
        raise ConfigError("area_steps > 0 but no area-level network was given; set area_steps to 0 "
                          "or pass the area network to re-train")
    frozen, l2sp, part = schedule.batch_norm_frozen, schedule.l2sp, schedule.trunk_part
    agreement = schedule.ema_agreement_px
    teacher = EmaTeacher(model, schedule.ema_decay, agreement) if agreement is not None else None
    phases = [
        _trunk_phase("trunk", model, schedule.trunk_steps, schedule.trunk_lr, schedule.stage_weights, (),
                     schedule.gamma, l2sp=l2sp, batch_norm_frozen=frozen, part=part, teacher=teacher),
        _refine_phase(model, schedule.refine_steps, schedule.refine_lr, (), schedule.gamma, None, l2sp=l2sp,
                      batch_norm_frozen=frozen, teacher=teacher),
    ]
    networks: dict[str, nn.Module] = {"stereo": model}
    if area is not None:
        networks["area"] = area
        phases.append(area_phase(model, area, schedule.area_steps, schedule.area_lr, schedule.area_milestones,
                                 schedule.gamma, schedule.delta))
    fingerprint = {"stage_weights": dict(schedule.stage_weights), "delta": schedule.delta}
    if frozen or l2sp:
        fingerprint.update(batch_norm_frozen=frozen, l2sp=l2sp)
    if part != "all":
        fingerprint.update(trunk_part=part)
    if teacher is not None:
        fingerprint.update(ema_agreement_px=agreement, ema_decay=schedule.ema_decay)
    return train(networks, phases, dataset, options, checkpoint=checkpoint, live_dir=live_dir, meta=meta,
                 fingerprint=fingerprint, description="adapt",
                 extra_state={"ema_teacher": teacher} if teacher is not None else None)
