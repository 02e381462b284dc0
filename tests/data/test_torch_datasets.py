"""Augmentations and the torch Datasets."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader

from ucfnet.data.augment import AugmentConfig, asymmetric_chromatic, asymmetric_occlusion, random_crop
from ucfnet.data.formats import write_image, write_kitti_disparity, write_pfm
from ucfnet.data.pairs import make_pair
from ucfnet.data.sampling import proportional_items
from ucfnet.data.torch_datasets import StereoEvalDataset, StereoTrainDataset
from ucfnet.errors import DatasetError, InputFileError

H, W = 20, 30


def _pair(root: Path, name: str, gt: bool = True, size: tuple[int, int] = (H, W)):
    """A pair whose left image and disparity both encode the pixel position, to check crops."""
    height, width = size
    ys, xs = np.mgrid[0:height, 0:width].astype(np.float32)
    left = np.stack([xs / (width - 1), ys / (height - 1), np.full_like(xs, 0.5)], axis=2)
    write_image(root / name / "im0.png", left)
    write_image(root / name / "im1.png", left[:, ::-1])
    disparity = None
    if gt:
        disparity = root / name / "disp0GT.pfm"
        write_pfm(disparity, xs + 1.0)
    return make_pair(root / name / "im0.png", root / name / "im1.png", dataset="middlebury", domain="target",
                     split="train", disparity=disparity)


def test_train_sample_shapes_and_crop_consistency(tmp_path):
    dataset = StereoTrainDataset([_pair(tmp_path, "a")], crop_hw=(8, 12), augment=False)
    sample = dataset[0]
    assert sample["left"].shape == sample["right"].shape == (3, 8, 12)
    assert sample["left"].dtype == torch.float32 and sample["disparity"].shape == (8, 12)
    assert 0 <= sample["left"].min() and sample["left"].max() <= 1
    # The same window is cut from image and disparity: the red channel encodes x, the GT is x + 1.
    x_from_image = sample["left"][0] * (W - 1)
    torch.testing.assert_close(x_from_image + 1, sample["disparity"], atol=0.1, rtol=0)
    assert sample["pair_id"] == dataset.pairs[0].pair_id


def test_a_scaled_pair_trains_at_its_scale_with_labels_times_the_scale(tmp_path):
    pair = replace(_pair(tmp_path, "a", size=(40, 60)), scale=0.5)  # GT x + 1 at 40x60
    sample = StereoTrainDataset([pair], crop_hw=(20, 30), augment=False)[0]
    assert sample["left"].shape == (3, 20, 30)  # the whole pair, seen at half size
    # nearest-pixel resize keeps input pixel 2j (+/- 1) at column j; its label halves: (2j + 1 + 1) / 2
    expected = torch.arange(30, dtype=torch.float32) + 1.0
    torch.testing.assert_close(sample["disparity"][0], expected, atol=0.5, rtol=0)


def test_train_samples_are_deterministic_per_seed_epoch_and_index(tmp_path):
    pairs = [_pair(tmp_path, "a"), _pair(tmp_path, "b")]

    def sample(seed=0, epoch=0, index=0):
        dataset = StereoTrainDataset(pairs, crop_hw=(8, 12), augment=True, seed=seed)
        dataset.set_epoch(epoch)
        return dataset[index]

    a, b = sample(), sample()
    for key in ("left", "right", "disparity"):
        torch.testing.assert_close(a[key], b[key], rtol=0, atol=0)
    differs = [not torch.equal(a["left"], other["left"]) for other in (sample(seed=1), sample(epoch=1))]
    assert all(differs)


def test_dataloader_with_workers_matches_single_process(tmp_path):
    pairs = [_pair(tmp_path, name) for name in "abcd"]
    dataset = StereoTrainDataset(pairs, crop_hw=(8, 12), seed=3)
    dataset.set_epoch(2)
    serial = list(DataLoader(dataset, batch_size=2, num_workers=0))
    parallel = list(DataLoader(dataset, batch_size=2, num_workers=2))
    for s, p in zip(serial, parallel):
        torch.testing.assert_close(s["left"], p["left"], rtol=0, atol=0)
        assert s["pair_id"] == p["pair_id"]


def test_images_smaller_than_the_crop_are_zero_padded(tmp_path):
    dataset = StereoTrainDataset([_pair(tmp_path, "a")], crop_hw=(H + 4, W + 6), augment=False)
    sample = dataset[0]
    assert sample["left"].shape == (3, H + 4, W + 6)
    assert torch.all(sample["disparity"][H:] == 0) and torch.all(sample["disparity"][:, W:] == 0)
    assert torch.all(sample["left"][:, H:] == 0)
    assert torch.all(sample["disparity"][:H, :W] > 0)


def test_label_paths_replace_ground_truth(tmp_path):
    pair = _pair(tmp_path, "a", gt=False)
    labels = np.zeros((H, W), np.float32)
    labels[5:10] = 7.25
    write_kitti_disparity(tmp_path / "label.png", labels)
    dataset = StereoTrainDataset([pair], crop_hw=(H, W), augment=False,
                                 label_paths={pair.pair_id: tmp_path / "label.png"})
    np.testing.assert_allclose(dataset[0]["disparity"].numpy(), labels)
    with pytest.raises(DatasetError, match="pseudo-label"):
        StereoTrainDataset([pair], crop_hw=(H, W), label_paths={})
    with pytest.raises(DatasetError, match="ground truth"):
        StereoTrainDataset([pair], crop_hw=(H, W))
    with pytest.raises(DatasetError, match="crop"):
        StereoTrainDataset([pair], crop_hw=(0, W), label_paths={pair.pair_id: tmp_path / "label.png"})


def test_label_of_the_wrong_size_names_the_file(tmp_path):
    pair = _pair(tmp_path, "a", gt=False)
    write_kitti_disparity(tmp_path / "label.png", np.ones((H + 1, W), np.float32))
    dataset = StereoTrainDataset([pair], crop_hw=(8, 8), label_paths={pair.pair_id: tmp_path / "label.png"})
    with pytest.raises(InputFileError, match=r"label\.png"):
        dataset[0]


def test_pixel_sampling_shares_an_epoch_by_pixel_count(tmp_path):
    # four pairs of 600 pixels (different shapes, so different pair ids) and one of 2,400
    small = [_pair(tmp_path, name, size=size) for name, size in zip("abcd", [(20, 30), (30, 20), (10, 60), (60, 10)])]
    large = _pair(tmp_path, "big", size=(80, 30))
    dataset = StereoTrainDataset([*small, large], crop_hw=(8, 12), augment=False, sampling="pixels")
    assert len(dataset) == 5  # the epoch length (and so a stage's step count) is unchanged
    counts = {}
    for epoch in range(4):
        dataset.set_epoch(epoch)
        ids = [dataset[i]["pair_id"] for i in range(len(dataset))]
        assert ids.count(large.pair_id) == 2  # quota 5 * 4/8 = 2.5: two or three, here two
        for pair_id in ids:
            counts[pair_id] = counts.get(pair_id, 0) + 1
    assert counts[large.pair_id] == 8 and sorted(counts.values())[:4] >= [2, 2, 2, 2]  # the small pairs take turns
    per_pair = StereoTrainDataset([*small, large], crop_hw=(8, 12), augment=False)
    assert [per_pair[i]["pair_id"] for i in range(5)] == [p.pair_id for p in (*small, large)]


def test_dataset_sampling_gives_each_dataset_an_equal_share(tmp_path):
    # three pairs of one dataset (600, 600 and 1,200 pixels) and one small pair of another
    small = [_pair(tmp_path, name, size=size) for name, size in zip("abc", [(20, 30), (30, 20), (40, 30)])]
    other = replace(_pair(tmp_path, "real", size=(10, 20)), dataset="kitti2015")
    dataset = StereoTrainDataset([*small, other], crop_hw=(8, 12), augment=False, sampling="dataset")
    assert len(dataset) == 4
    for epoch in range(3):
        dataset.set_epoch(epoch)
        ids = [dataset[i]["pair_id"] for i in range(len(dataset))]
        # quotas 4 * 1/2 for the other dataset; 4 * 1/2 * (1/4, 1/4, 1/2) = 0.5, 0.5, 1 within the first
        assert ids.count(other.pair_id) == 2 and ids.count(small[2].pair_id) == 1
        assert ids.count(small[0].pair_id) + ids.count(small[1].pair_id) == 1
    by_pixels = StereoTrainDataset([*small, other], crop_hw=(8, 12), augment=False, sampling="pixels")
    assert [by_pixels[i]["pair_id"] for i in range(4)].count(other.pair_id) == 0  # 200 of 2,600 pixels


def test_proportional_items_apportion_exactly():
    items = proportional_items([100, 100, 800], seed=0, epoch=0)
    assert len(items) == 3 and np.bincount(items, minlength=3).tolist() == [0, 0, 3]
    assert np.bincount(proportional_items([1] * 6, seed=3, epoch=9)).tolist() == [1] * 6
    with pytest.raises(DatasetError, match="positive weight"):
        proportional_items([10, 0], seed=0, epoch=0)


def test_an_unknown_sampling_is_one_error(tmp_path):
    with pytest.raises(DatasetError, match="sampling 'area': expected one of pair, pixels, dataset"):
        StereoTrainDataset([_pair(tmp_path, "a")], crop_hw=(8, 12), sampling="area")

    rng = np.random.default_rng(0)
    image = rng.uniform(0.2, 0.8, size=(16, 16, 3)).astype(np.float32)
    left, right = asymmetric_chromatic(rng, image, image.copy(), AugmentConfig())
    assert left.dtype == np.float32 and 0 <= left.min() and left.max() <= 1
    assert not np.allclose(left, right)
    assert not np.allclose(left, image)


def test_asymmetric_occlusion_fills_a_rectangle_with_the_mean():
    rng = np.random.default_rng(0)
    image = rng.uniform(size=(40, 60, 3)).astype(np.float32)
    config = AugmentConfig(occlusion_probability=1.0, occlusion_size=(10, 20))
    out = asymmetric_occlusion(rng, image, config)
    changed = np.any(out != image, axis=2)
    rows, cols = np.nonzero(changed)
    assert 10 * 10 * 0.9 <= changed.sum() <= 20 * 20
    assert changed[rows.min():rows.max() + 1, cols.min():cols.max() + 1].mean() > 0.95  # a rectangle
    np.testing.assert_allclose(out[rows[0], cols[0]], image.reshape(-1, 3).mean(axis=0), rtol=1e-5)
    untouched = asymmetric_occlusion(rng, image, AugmentConfig(occlusion_probability=0.0))
    np.testing.assert_array_equal(untouched, image)


def test_random_crop_uses_one_window_for_all_arrays():
    rng = np.random.default_rng(0)
    a = np.arange(100, dtype=np.float32).reshape(10, 10)
    crop_a, crop_b = random_crop(rng, (4, 5), a, a * 2)
    np.testing.assert_array_equal(crop_b, crop_a * 2)
    assert crop_a.shape == (4, 5)


def test_eval_dataset_full_images_and_missing_gt(tmp_path):
    pairs = [_pair(tmp_path, "a"), _pair(tmp_path, "b", gt=False, size=(H + 2, W))]
    dataset = StereoEvalDataset(pairs)
    with_gt, without_gt = dataset[0], dataset[1]
    assert with_gt["has_gt"] and not without_gt["has_gt"]
    assert with_gt["left"].shape == (3, H, W) and without_gt["left"].shape == (3, H + 2, W)
    assert torch.all(without_gt["disparity"] == 0) and without_gt["disparity"].shape == (H + 2, W)
    assert with_gt["disparity"][0, 3] == pytest.approx(4.0)
    assert set(with_gt) == {"left", "right", "disparity", "pair_id", "has_gt"}


def test_eval_dataset_reports_size_mismatch_after_files_change(tmp_path):
    pair = _pair(tmp_path, "a")
    write_image(pair.right, np.zeros((H, W + 1, 3), np.float32))
    with pytest.raises(InputFileError, match="differs"):
        StereoEvalDataset([pair])[0]


def test_strong_augmentation_changes_the_views_but_not_the_disparity(tmp_path):
    from ucfnet.data.campaign_augment import GeneralisingAugment

    pair = _pair(tmp_path, "a")
    plain = StereoTrainDataset([pair], crop_hw=(H, W), augment=False)[0]
    strong = StereoTrainDataset([pair], crop_hw=(H, W), augment=True, augmentation=GeneralisingAugment())
    sample, again = strong[0], strong[0]
    assert torch.equal(sample["left"], again["left"]) and torch.equal(sample["right"], again["right"])
    assert not torch.equal(sample["right"], plain["right"])
    assert torch.equal(sample["disparity"], plain["disparity"])
