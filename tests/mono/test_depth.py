"""Disparity ↔ depth conversion and the Eigen monocular depth metrics."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from ucfnet.errors import InvalidInputError
from ucfnet.mono.depth import (
    EigenMetricsAccumulator,
    depth_to_disparity,
    disparity_to_depth,
    eigen_metrics,
    eigen_metrics_over_images,
    garg_crop_mask,
)


def test_disparity_to_depth_values_and_invalid() -> None:
    disparity = np.array([[0.0, 1.0, 2.0, -1.0, np.nan, np.inf]], dtype=np.float32)
    depth = disparity_to_depth(disparity, focal=10.0, baseline=0.5)
    assert isinstance(depth, np.ndarray)
    np.testing.assert_allclose(depth, [[0.0, 5.0, 2.5, 0.0, 0.0, 0.0]])
    capped = disparity_to_depth(torch.from_numpy(disparity), focal=10.0, baseline=0.5, max_depth=4.0)
    assert isinstance(capped, torch.Tensor)
    assert capped.tolist() == [[0.0, 4.0, 2.5, 0.0, 0.0, 0.0]]


def test_round_trip() -> None:
    disparity = torch.tensor([[0.0, 0.5, 3.0, 120.0]])
    focal, baseline = 721.5377, 0.54
    back = depth_to_disparity(disparity_to_depth(disparity, focal, baseline), focal, baseline)
    assert torch.allclose(back, disparity, rtol=1e-6)


def test_bad_calibration() -> None:
    with pytest.raises(InvalidInputError, match="baseline"):
        disparity_to_depth(np.ones((2, 2)), focal=700.0, baseline=0.0)
    with pytest.raises(InvalidInputError, match="focal"):
        depth_to_disparity(np.ones((2, 2)), focal=float("nan"), baseline=0.5)


# five valid pixels with ratios 2, 1, 1.2, 1.6, 1/0.7 (δ thresholds 1.25, 1.5625, 1.953125); one invalid
GT = np.array([[2.0, 4.0, 10.0], [5.0, 5.0, 0.0]])
PRED = np.array([[1.0, 4.0, 12.0], [8.0, 3.5, 7.0]])


def test_eigen_metrics_hand_computed() -> None:
    metrics = eigen_metrics(PRED, GT)
    pairs = [(2.0, 1.0), (4.0, 4.0), (10.0, 12.0), (5.0, 8.0), (5.0, 3.5)]
    assert metrics["n_pixels"] == 5
    assert metrics["abs_rel"] == pytest.approx((0.5 + 0 + 0.2 + 0.6 + 0.3) / 5)
    assert metrics["sq_rel"] == pytest.approx((1 / 2 + 0 + 4 / 10 + 9 / 5 + 2.25 / 5) / 5)
    assert metrics["rmse"] == pytest.approx(math.sqrt((1 + 0 + 4 + 9 + 2.25) / 5))
    log_sq = sum((math.log(p) - math.log(g)) ** 2 for g, p in pairs)
    assert metrics["rmse_log"] == pytest.approx(math.sqrt(log_sq / 5))
    assert metrics["a1"] == pytest.approx(2 / 5)
    assert metrics["a2"] == pytest.approx(3 / 5)
    assert metrics["a3"] == pytest.approx(4 / 5)


def test_eigen_metrics_depth_range() -> None:
    gt = np.array([[5.0, 50.0, 0.0005]])
    pred = np.array([[100.0, 1.0, 1.0]])
    metrics = eigen_metrics(pred, gt, min_depth=1e-3, max_depth=10.0)
    # only gt = 5 is in (1e-3, 10); the prediction 100 is clipped to 10
    assert metrics["n_pixels"] == 1
    assert metrics["abs_rel"] == pytest.approx(1.0)


def test_eigen_metrics_accept_tensors_and_report_nan_when_empty() -> None:
    metrics = eigen_metrics(torch.ones(3, 4), torch.zeros(3, 4))
    assert metrics["n_pixels"] == 0
    assert math.isnan(metrics["rmse"])
    with pytest.raises(InvalidInputError, match="gt_depth"):
        eigen_metrics(np.ones((3, 4)), np.ones((4, 3)))


def test_garg_crop_mask_on_kitti_size() -> None:
    mask = garg_crop_mask(375, 1242)
    # rows int(0.408·375)=153 … int(0.992·375)=371, cols int(0.036·1242)=44 … int(0.964·1242)=1197
    assert mask.sum() == (371 - 153) * (1197 - 44)
    assert mask[153, 44] and mask[370, 1196]
    assert not mask[152, 44] and not mask[153, 43] and not mask[371, 600] and not mask[200, 1197]


def test_garg_crop_excludes_errors_outside() -> None:
    gt = np.full((100, 200), 10.0)
    pred = gt.copy()
    pred[:30] = 20.0  # the crop starts at row 40
    assert eigen_metrics(pred, gt, garg_crop=True)["abs_rel"] == pytest.approx(0.0)
    assert eigen_metrics(pred, gt)["abs_rel"] == pytest.approx(0.3)


def test_metrics_are_averaged_per_image() -> None:
    one_pixel_gt = np.zeros((2, 2))
    one_pixel_gt[0, 0] = 5.0
    one_pixel_pred = np.full((2, 2), 10.0)  # abs_rel 1 on its single pixel
    four_pixel_gt = np.full((2, 2), 5.0)  # abs_rel 0 on four pixels
    empty_gt = np.zeros((2, 2))
    accumulator = EigenMetricsAccumulator()
    accumulator.add(one_pixel_pred, one_pixel_gt)
    accumulator.add(four_pixel_gt.copy(), four_pixel_gt)
    accumulator.add(one_pixel_pred, empty_gt)
    result = accumulator.result()
    assert result["abs_rel"] == pytest.approx(0.5)  # per-pixel pooling would give 0.2
    assert (result["n_images"], result["n_skipped"], result["n_pixels"]) == (2, 1, 5)
    pooled = eigen_metrics_over_images([(one_pixel_pred, one_pixel_gt), (four_pixel_gt, four_pixel_gt)])
    assert pooled["abs_rel"] == pytest.approx(0.5)
