"""On-the-fly pre-training scenes: fresh every epoch, reproducible, the run's seed draws only the augmentation."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from ucfnet.data.generated import GeneratedStereoDataset
from ucfnet.data.synthetic import SyntheticSpec
from ucfnet.errors import DatasetError

SPEC = SyntheticSpec(n_pairs=4, height=64, width=128, min_disparity=1.0, max_disparity=24.0, seed=3)


def _items(seed: int = 0, epoch: int = 0, augment: bool = False) -> GeneratedStereoDataset:
    items = GeneratedStereoDataset(SPEC, "source", (48, 96), n_per_epoch=4, augment=augment, seed=seed)
    items.set_epoch(epoch)
    return items


def test_samples_have_the_crop_size_and_exact_disparity():
    sample = _items()[1]
    assert sample["left"].shape == sample["right"].shape == (3, 48, 96)
    assert sample["disparity"].shape == (48, 96) and sample["disparity"].dtype == torch.float32
    assert 1.0 - 1e-3 <= float(sample["disparity"].min()) and float(sample["disparity"].max()) <= 24.0 + 1e-3
    assert sample["pair_id"] == "generated-source-0000001"


def test_every_epoch_brings_new_scenes_and_a_sample_is_reproducible():
    first, again, later = _items()[2], _items()[2], _items(epoch=1)[2]
    torch.testing.assert_close(first["left"], again["left"])
    assert later["pair_id"] == "generated-source-0000006"
    assert not torch.equal(first["disparity"], later["disparity"])


def test_the_run_seed_changes_the_augmentation_not_the_scene():
    a, b = _items(seed=0, augment=True)[0], _items(seed=1, augment=True)[0]
    torch.testing.assert_close(a["disparity"], b["disparity"])
    assert not torch.equal(a["left"], b["left"])
    np.testing.assert_array_equal(a["pair_id"], b["pair_id"])


def test_bad_sizes_are_one_clear_error():
    with pytest.raises(DatasetError, match="crop"):
        GeneratedStereoDataset(SPEC, "source", (4, 96), n_per_epoch=4)
    with pytest.raises(DatasetError, match="epoch"):
        GeneratedStereoDataset(SPEC, "source", (48, 96), n_per_epoch=0)
    with pytest.raises(IndexError):
        _items()[4]
