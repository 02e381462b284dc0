"""Pre-training pairs rendered on the fly: a fresh synthetic scene for every sample, none seen twice.

The fixed source dataset shows each of its pairs once an epoch, so a short pre-training sees the
same few hundred scenes again and again. :class:`GeneratedStereoDataset` renders sample ``index``
of epoch ``epoch`` as scene ``epoch · n_per_epoch + index`` of the domain's generator (stream 1 of
:func:`~ucfnet.data.synthetic.scene_rng`, so never one of the written pairs), directly at the crop
size, then applies the same augmentations as :class:`~ucfnet.data.torch_datasets.StereoTrainDataset`.
The scenes depend only on the domain's spec (its seed included); ``seed`` (the run's seed) draws
the augmentations, and the training loop's permutation of the indices is the data order.
"""

from __future__ import annotations

import numpy as np
import torch
from torch.utils.data import Dataset

from ucfnet.data.augment import AugmentConfig, augment_pair
from ucfnet.data.synthetic import SyntheticSpec, render_scene, scene_rng
from ucfnet.data.torch_datasets import to_chw
from ucfnet.errors import DatasetError

#: the scene stream of :func:`scene_rng` the on-the-fly pairs come from (0 is the written dataset)
GENERATED_STREAM = 1


class GeneratedStereoDataset(Dataset):
    """``n_per_epoch`` fresh scenes of domain ``kind`` an epoch, rendered at ``crop_hw``, with ground truth."""

    def __init__(self, spec: SyntheticSpec, kind: str, crop_hw: tuple[int, int], n_per_epoch: int,
                 augment: bool = True, seed: int = 0, augmentation: AugmentConfig | None = None) -> None:
        crop_h, crop_w = (int(v) for v in crop_hw)
        if crop_h < 8 or crop_w < 8:
            raise DatasetError(f"generated pre-training pairs: crop {crop_hw}; expected at least 8x8")
        if n_per_epoch < 1:
            raise DatasetError(f"generated pre-training pairs: {n_per_epoch} a epoch; expected at least 1")
        self.spec, self.kind = spec, kind
        self.crop_hw = (crop_h, crop_w)
        self.n_per_epoch = int(n_per_epoch)
        self.augment, self.seed = augment, int(seed)
        self.augmentation = augmentation or AugmentConfig()
        self.epoch = 0

    def set_epoch(self, epoch: int) -> None:
        """Select the scenes and augmentations of ``epoch``."""
        self.epoch = int(epoch)

    def __len__(self) -> int:
        return self.n_per_epoch

    def scene_index(self, index: int) -> int:
        """The generator index of sample ``index`` of the current epoch."""
        return self.epoch * self.n_per_epoch + int(index)

    def __getitem__(self, index: int) -> dict[str, torch.Tensor | str]:
        if not 0 <= index < self.n_per_epoch:
            raise IndexError(index)
        scene_index = self.scene_index(index)
        spec = self.spec
        scene = render_scene(scene_rng(spec.seed, self.kind, scene_index, GENERATED_STREAM), self.kind,
                             *self.crop_hw, spec.min_disparity, spec.max_disparity, spec.grayscale)
        left, right = scene.left, scene.right
        if self.augment:
            rng = np.random.default_rng([self.seed, self.epoch, int(index)])
            left, right = augment_pair(rng, left, right, self.augmentation)
        return {
            "left": to_chw(left), "right": to_chw(right),
            "disparity": torch.from_numpy(scene.disparity),
            "pair_id": f"generated-{self.kind}-{scene_index:07d}",
        }
