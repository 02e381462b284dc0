"""The one training engine: pre-training, area-level network, adaptation, monocular depth.

``engine.train`` is the loop (phases, deterministic data stream, checkpoints and resume, DVCLive
curves, DDP under torchrun); ``stereo``, ``area`` and ``mono`` build the paper's phases on it.
"""

from ucfnet.training.area import train_area_net
from ucfnet.training.engine import Phase, TrainingError, TrainResult, train
from ucfnet.training.mono import DepthTargets, train_mono
from ucfnet.training.schedules import (
    AdaptSchedule,
    AreaSchedule,
    LoopOptions,
    MonoSchedule,
    PretrainSchedule,
    epochs_to_steps,
    lr_at,
)
from ucfnet.training.stereo import adapt, pretrain, stereo_dataset

__all__ = [
    "AdaptSchedule",
    "AreaSchedule",
    "DepthTargets",
    "LoopOptions",
    "MonoSchedule",
    "Phase",
    "PretrainSchedule",
    "TrainResult",
    "TrainingError",
    "adapt",
    "epochs_to_steps",
    "lr_at",
    "pretrain",
    "stereo_dataset",
    "train",
    "train_area_net",
    "train_mono",
]
