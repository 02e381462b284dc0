"""Stereo smooth-L1 loss: masking of invalid ground truth, stage weights, the empty case."""

from __future__ import annotations

import math

import pytest
import torch

from ucfnet.losses.stereo import StereoLossError, stereo_loss, valid_disparity_mask


def _smooth_l1(x: float) -> float:
    return 0.5 * x * x if abs(x) < 1 else abs(x) - 0.5


def test_invalid_ground_truth_is_ignored() -> None:
    target = torch.tensor([[[10.0, 0.0, math.nan], [math.inf, 300.0, 20.0]]])
    prediction = torch.tensor([[[10.5, 99.0, 99.0], [99.0, 99.0, 23.0]]], requires_grad=True)
    loss = stereo_loss({"stage1": prediction}, target, {"stage1": 1.0}, max_disp=256)
    expected = (_smooth_l1(0.5) + _smooth_l1(3.0)) / 2
    assert loss.item() == pytest.approx(expected)
    loss.backward()
    grad = prediction.grad[0]
    # Only the two valid pixels receive gradient; invalid ones (0, NaN, inf, ≥ max_disp) none.
    assert grad[0, 0].item() == pytest.approx(0.25)  # d/dp ½(p − t)² / 2 = (p − t) / 2
    assert grad[1, 2].item() == pytest.approx(0.5)
    assert grad[0, 1] == 0 and grad[0, 2] == 0 and grad[1, 0] == 0 and grad[1, 1] == 0


def test_max_disp_bound_is_exclusive() -> None:
    mask = valid_disparity_mask(torch.tensor([63.9, 64.0, 0.1, -1.0]), max_disp=64)
    assert mask.tolist() == [True, False, True, False]


def test_stage_weights_sum_and_unweighted_stages_are_ignored() -> None:
    target = torch.full((1, 2, 2), 5.0)
    stages = {"stage3": target + 2.0, "stage2": target + 0.5, "stage1": target, "refined": target - 4.0}
    loss = stereo_loss(stages, target, {"stage3": 0.5, "stage2": 2.0}, max_disp=64)
    assert loss.item() == pytest.approx(0.5 * 1.5 + 2.0 * 0.125)


def test_all_invalid_batch_gives_zero_loss_that_backpropagates() -> None:
    target = torch.tensor([[[0.0, math.nan], [math.inf, 500.0]]])
    prediction = torch.randn(1, 2, 2, requires_grad=True)
    loss = stereo_loss({"refined": prediction}, target, {"refined": 1.0}, max_disp=192)
    assert loss.item() == 0.0
    loss.backward()
    assert torch.isfinite(prediction.grad).all() and (prediction.grad == 0).all()


def test_extra_mask_restricts_pixels() -> None:
    target = torch.tensor([[[1.0, 2.0]]])
    prediction = torch.tensor([[[1.0, 12.0]]])
    mask = torch.tensor([[[True, False]]])
    assert stereo_loss({"stage1": prediction}, target, {"stage1": 1.0}, 64, mask=mask).item() == 0.0


def test_bad_weights_and_shapes_raise_clear_errors() -> None:
    target = torch.ones(1, 2, 2)
    with pytest.raises(StereoLossError, match="refined"):
        stereo_loss({"stage1": target}, target, {"refined": 1.0}, 64)
    with pytest.raises(StereoLossError, match="empty"):
        stereo_loss({"stage1": target}, target, {}, 64)
    with pytest.raises(StereoLossError, match="shape"):
        stereo_loss({"stage1": torch.ones(1, 3, 2)}, target, {"stage1": 1.0}, 64)
    assert issubclass(StereoLossError, ValueError)
