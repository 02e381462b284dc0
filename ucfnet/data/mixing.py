"""Source crops with ground truth mixed into a round's pseudo-labelled items (``rounds.rK.source_fraction``).

A remedy for forgetting beyond the paper (rehearsal): of each epoch's items a fraction ``f`` are
crops of the source domain with their ground truth, the rest the round's target items as they
were. The target items keep their number (``len(target)``), so ``f`` adds
``round(len(target) · f / (1 − f))`` source items an epoch, and a round's steps grow by
``1 / (1 − f)`` at the same ``epochs``. Which source pairs an epoch draws is a function of
(seed, epoch), so a resumed run sees the same ones.
"""

from __future__ import annotations

import numpy as np
from torch.utils.data import Dataset

from ucfnet.config import MAX_SOURCE_FRACTION
from ucfnet.data.torch_datasets import StereoTrainDataset
from ucfnet.errors import DatasetError


def source_items(n_target: int, fraction: float) -> int:
    """How many source items an epoch of ``n_target`` target items gets at ``fraction``."""
    if not 0 <= fraction <= MAX_SOURCE_FRACTION:
        raise DatasetError(f"source_fraction {fraction}: expected a fraction from 0 to {MAX_SOURCE_FRACTION}")
    return round(n_target * fraction / (1 - fraction))


class SourceMixedDataset(Dataset):
    """``target``'s items, then ``source_items`` crops of ``source`` (ground truth), re-drawn each epoch."""

    def __init__(self, target: StereoTrainDataset, source: StereoTrainDataset, fraction: float,
                 seed: int = 0) -> None:
        if source.label_paths is not None:
            raise DatasetError("source mixing: the source items must carry their ground truth, not pseudo-labels")
        self.target, self.source, self.seed = target, source, int(seed)
        self.n_target = len(target)
        self.n_source = source_items(self.n_target, fraction)
        self.set_epoch(0)

    def set_epoch(self, epoch: int) -> None:
        """Select the epoch's target items and which source pairs its source items crop."""
        self.epoch = int(epoch)
        self.target.set_epoch(epoch)
        self.source.set_epoch(epoch)
        rng = np.random.default_rng([self.seed, self.epoch, 4241])
        draws = -(-self.n_source // len(self.source)) if self.n_source else 0
        order = np.concatenate([rng.permutation(len(self.source)) for _ in range(draws)] or [np.zeros(0, int)])
        self._source = order[: self.n_source]

    def __len__(self) -> int:
        return self.n_target + self.n_source

    def __getitem__(self, index: int) -> dict:
        index = int(index)
        if index < self.n_target:
            return self.target[index]
        return self.source[int(self._source[index - self.n_target])]
