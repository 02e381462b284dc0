"""Source crops with ground truth mixed into a round's pseudo-labelled items (``source_fraction``)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from ucfnet.data.formats import write_image, write_kitti_disparity, write_pfm
from ucfnet.data.mixing import SourceMixedDataset, source_items
from ucfnet.data.pairs import make_pair
from ucfnet.data.torch_datasets import StereoTrainDataset
from ucfnet.errors import DatasetError

H, W = 16, 24


def _pairs(root: Path, prefix: str, n: int, disparity: float, labelled: bool = False):
    """Pairs whose ground truth (or pseudo-label) is one constant, so an item tells where it came from."""
    pairs, labels = [], {}
    for i in range(n):
        folder = root / f"{prefix}{i}"
        image = np.full((H, W, 3), 0.1 + 0.05 * i + (0.4 if prefix == "source" else 0.0), np.float32)
        write_image(folder / "im0.png", image)
        write_image(folder / "im1.png", image)
        write_pfm(folder / "disp0GT.pfm", np.full((H, W), disparity, np.float32))
        pair = make_pair(folder / "im0.png", folder / "im1.png", dataset=prefix, domain=prefix, split="train",
                         disparity=folder / "disp0GT.pfm")
        pairs.append(pair)
        if labelled:
            labels[pair.pair_id] = folder / "label.png"
            write_kitti_disparity(labels[pair.pair_id], np.full((H, W), disparity, np.float32))
    return pairs, (labels if labelled else None)


def _datasets(tmp_path: Path, n_target: int = 4, n_source: int = 3):
    target_pairs, labels = _pairs(tmp_path, "target", n_target, 5.0, labelled=True)
    source_pairs, _ = _pairs(tmp_path, "source", n_source, 9.0)
    target = StereoTrainDataset(target_pairs, (8, 12), augment=False, label_paths=labels)
    source = StereoTrainDataset(source_pairs, (8, 12), augment=False)
    return target, source


def test_a_fraction_of_each_epoch_is_source_crops_with_their_ground_truth(tmp_path: Path) -> None:
    target, source = _datasets(tmp_path)
    mixed = SourceMixedDataset(target, source, 0.5, seed=3)
    assert len(mixed) == 8 and mixed.n_source == 4
    values = [float(mixed[i]["disparity"].max()) for i in range(len(mixed))]
    assert values == [5.0] * 4 + [9.0] * 4
    # four source items from three source pairs: every pair once before any repeats
    assert len({mixed[i]["pair_id"] for i in range(4, 7)}) == 3


def test_the_source_items_are_a_function_of_seed_and_epoch(tmp_path: Path) -> None:
    target, source = _datasets(tmp_path, n_target=4, n_source=3)
    first, again = SourceMixedDataset(target, source, 0.3, seed=1), SourceMixedDataset(target, source, 0.3, seed=1)

    def ids(mixed: SourceMixedDataset, epoch: int) -> list[str]:
        mixed.set_epoch(epoch)
        return [mixed[i]["pair_id"] for i in range(mixed.n_target, len(mixed))]

    drawn = [ids(first, epoch) for epoch in range(6)]
    assert drawn == [ids(again, epoch) for epoch in range(6)]
    assert len({tuple(d) for d in drawn}) > 1  # re-drawn from epoch to epoch
    assert torch.equal(first[0]["left"], target[0]["left"])


def test_source_items_count_and_the_fraction_range() -> None:
    assert source_items(41, 0.0) == 0 and source_items(41, 0.5) == 41 and source_items(40, 0.2) == 10
    with pytest.raises(DatasetError, match="source_fraction"):
        source_items(41, 0.95)


def test_a_pseudo_labelled_source_is_refused(tmp_path: Path) -> None:
    target, _ = _datasets(tmp_path)
    with pytest.raises(DatasetError, match="ground truth"):
        SourceMixedDataset(target, target, 0.5)
