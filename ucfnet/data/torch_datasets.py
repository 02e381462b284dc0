"""torch Datasets over :class:`StereoPair` lists: random-crop training samples and full-size evaluation.

Samples are dicts: ``left``/``right`` (3, h, w) float32 in [0, 1], ``disparity`` (h, w) float32
with 0 = invalid, ``pair_id``; evaluation samples add ``has_gt``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import Dataset

from ucfnet.data.augment import AugmentConfig, augment_pair, random_crop
from ucfnet.data.campaign_augment import GeneralisingAugment, generalising_augment
from ucfnet.data.formats import read_disparity, read_image, read_kitti_disparity
from ucfnet.data.pairs import StereoPair
from ucfnet.data.rescale import resize_image, sparse_disparity_at_scale
from ucfnet.data.sampling import item_weights, proportional_items
from ucfnet.errors import DatasetError, InputFileError


def to_chw(image: np.ndarray) -> torch.Tensor:
    """An (h, w, 3) image as a contiguous (3, h, w) tensor."""
    return torch.from_numpy(np.ascontiguousarray(image.transpose(2, 0, 1)))


def _load_pair(pair: StereoPair) -> tuple[np.ndarray, np.ndarray]:
    left, right = read_image(pair.left), read_image(pair.right)
    if left.shape != right.shape:
        raise InputFileError(
            f"{pair.right}: size {right.shape[0]}x{right.shape[1]} differs from the left image"
            f" {pair.left} ({left.shape[0]}x{left.shape[1]})"
        )
    return left, right


def _check_disparity(disparity: np.ndarray, path: Path, image: np.ndarray) -> np.ndarray:
    if disparity.shape != image.shape[:2]:
        raise InputFileError(
            f"{path}: disparity is {disparity.shape[0]}x{disparity.shape[1]} but the images are"
            f" {image.shape[0]}x{image.shape[1]} (expected equal sizes)"
        )
    return disparity


class StereoTrainDataset(Dataset):
    """Random crops with the paper's augmentations, reproducible from (seed, epoch, index).

    With ``label_paths`` ({pair_id: KITTI PNG}) the disparity comes from those pseudo-labels
    instead of the ground truth. Call :meth:`set_epoch` before each epoch; DataLoader workers see
    the new epoch when they are (re)started, i.e. with ``persistent_workers=False``.
    ``sampling`` (:mod:`ucfnet.data.sampling`) other than ``pair`` keeps ``len(pairs)`` items an epoch
    but gives each pair a share of them by pixel count, overall (``pixels``) or within its dataset
    (``dataset``); each item crops afresh. A pair with a ``scale`` other than 1 (its spec's
    ``?scale=``) is resized by it before cropping, its disparity (labels or ground truth, at the
    input resolution) nearest-pixel resized and multiplied by it: the network trains at the scale
    it predicts at. ``augmentation`` is the paper's (an :class:`AugmentConfig`, the default) or the
    campaign's photometric and right-view parts (a :class:`GeneralisingAugment`: no rescale).
    """

    def __init__(
        self, pairs: Sequence[StereoPair], crop_hw: tuple[int, int], augment: bool = True, seed: int = 0,
        label_paths: Mapping[str, Path] | None = None,
        augmentation: AugmentConfig | GeneralisingAugment | None = None,
        sampling: str = "pair",
    ) -> None:
        crop_h, crop_w = (int(v) for v in crop_hw)
        if crop_h < 1 or crop_w < 1:
            raise DatasetError(f"crop size {crop_hw}: expected two positive integers (height, width)")
        if not pairs:
            raise DatasetError("training dataset: no pairs given (expected at least one)")
        if label_paths is None:
            unlabelled = [p.pair_id for p in pairs if p.disparity is None]
            what = "ground truth"
        else:
            unlabelled = [p.pair_id for p in pairs if p.pair_id not in label_paths]
            what = "a pseudo-label file"
        if unlabelled:
            raise DatasetError(
                f"training dataset: {len(unlabelled)} pair(s) without {what} (e.g. {unlabelled[:3]});"
                " every training pair needs a disparity"
            )
        self.pairs = list(pairs)
        self.crop_hw = (crop_h, crop_w)
        self.augment = augment
        self.seed = int(seed)
        self.label_paths = None if label_paths is None else {k: Path(v) for k, v in label_paths.items()}
        self.augmentation = augmentation or AugmentConfig()
        self.weights = item_weights(sampling, self.pairs)
        self.set_epoch(0)

    def set_epoch(self, epoch: int) -> None:
        """Select the crops and augmentations of ``epoch`` (and, by pixels, its pairs)."""
        self.epoch = int(epoch)
        self._items = (np.arange(len(self.pairs)) if self.weights is None
                       else proportional_items(self.weights, self.seed, self.epoch))

    def __len__(self) -> int:
        return len(self.pairs)

    def _disparity(self, pair: StereoPair, image: np.ndarray) -> np.ndarray:
        if self.label_paths is not None:
            path = self.label_paths[pair.pair_id]
            return _check_disparity(read_kitti_disparity(path), path, image)
        return _check_disparity(read_disparity(pair.disparity), pair.disparity, image)

    def __getitem__(self, index: int) -> dict[str, torch.Tensor | str | bool]:
        pair = self.pairs[int(self._items[index])]
        rng = np.random.default_rng([self.seed, self.epoch, index])
        left, right = _load_pair(pair)
        disparity = self._disparity(pair, left)
        if pair.scale != 1.0:
            left, right = resize_image(left, pair.scale), resize_image(right, pair.scale)
            disparity = sparse_disparity_at_scale(disparity, pair.scale)
        left, right, disparity = random_crop(rng, self.crop_hw, left, right, disparity)
        if self.augment and isinstance(self.augmentation, GeneralisingAugment):
            left, right = generalising_augment(rng, left, right, self.augmentation)
        elif self.augment:
            left, right = augment_pair(rng, left, right, self.augmentation)
        return {"left": to_chw(left), "right": to_chw(right), "disparity": torch.from_numpy(disparity),
                "pair_id": pair.pair_id, "pseudo_label": self.label_paths is not None}


class StereoEvalDataset(Dataset):
    """Full-size pairs without augmentation; ``disparity`` is all-zero where a pair has no GT."""

    def __init__(self, pairs: Sequence[StereoPair]) -> None:
        self.pairs = list(pairs)

    def __len__(self) -> int:
        return len(self.pairs)

    def __getitem__(self, index: int) -> dict[str, torch.Tensor | str | bool]:
        pair = self.pairs[index]
        left, right = _load_pair(pair)
        if pair.disparity is None:
            disparity = np.zeros(left.shape[:2], np.float32)
        else:
            disparity = _check_disparity(read_disparity(pair.disparity), pair.disparity, left)
        return {"left": to_chw(left), "right": to_chw(right), "disparity": torch.from_numpy(disparity),
                "pair_id": pair.pair_id, "has_gt": pair.has_gt}
