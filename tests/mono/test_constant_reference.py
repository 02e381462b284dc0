"""The monocular constant reference: the pseudo-labels' median depth, predicted everywhere."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from ucfnet.data.formats import read_disparity, write_kitti_disparity
from ucfnet.data.specs import resolve_dataset
from ucfnet.data.synthetic import generate_synthetic_domain
from ucfnet.errors import DatasetError
from ucfnet.mono.depth import disparity_to_depth
from ucfnet.mono.experiment import ConstantDepth, evaluate_mono, focal_baseline_metres, median_label_depth


def test_median_label_depth_pools_every_labelled_pixel(tmp_path: Path) -> None:
    first, second = np.zeros((4, 5), np.float32), np.zeros((4, 5), np.float32)
    first[0, :3] = [10.0, 20.0, 40.0]  # depths 8, 4, 2 with f·B = 80
    second[1, :2] = [5.0, 80.0]  # depths 8, 0.5 with f·B = 40
    write_kitti_disparity(tmp_path / "a.png", first)
    write_kitti_disparity(tmp_path / "b.png", second)
    depth = median_label_depth({"a": tmp_path / "a.png", "b": tmp_path / "b.png"}, {"a": 80.0, "b": 40.0})
    assert depth == pytest.approx(np.median([8.0, 4.0, 2.0, 8.0, 0.5]))
    write_kitti_disparity(tmp_path / "empty.png", np.zeros((4, 5), np.float32))
    with pytest.raises(DatasetError, match="no labelled pixel"):
        median_label_depth({"a": tmp_path / "empty.png"}, {"a": 80.0})


def test_constant_depth_scores_as_its_distance_to_the_ground_truth(tmp_path: Path) -> None:
    generate_synthetic_domain(tmp_path / "target", "target", n_pairs=2, height=40, width=80, max_disparity=24.0,
                              seed=0)
    pairs = resolve_dataset(f"middlebury:{tmp_path / 'target'}", tmp_path)
    focal_baseline = focal_baseline_metres(pairs)
    image = torch.rand(2, 3, 40, 80)
    assert torch.equal(ConstantDepth(2.5)(image), torch.full((2, 40, 80), 2.5))
    gt = [disparity_to_depth(read_disparity(p.disparity), focal_baseline[p.pair_id], 1.0) for p in pairs]
    depth = 3.0
    expected = np.mean([np.mean(np.abs(depth - g[g > 0]) / g[g > 0]) for g in gt])
    metrics = evaluate_mono(ConstantDepth(depth), pairs, focal_baseline, torch.device("cpu"), max_depth=1e6)
    assert metrics["abs_rel"] == pytest.approx(expected, rel=1e-5)
