"""Left-right consistency of our network and of OpenCV SGBM."""

from __future__ import annotations

from typing import ClassVar

import cv2
import numpy as np
import pytest
import torch
from torch import nn

from ucfnet.data.classical_stereo import lrc_discrepancy, lrc_mask, sgbm_disparity, warp_right_to_left
from ucfnet.errors import ConfigError
from ucfnet.evaluation.baselines import network_lrc
from ucfnet.io.checkpoints import Checkpoint

H, W = 8, 60
BACKGROUND, FOREGROUND = 2.0, 8.0
FG_START, FG_END = 30, 45  # foreground columns in the left view


def _scene() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A foreground block in front of a plane: left disparity, right disparity (forward-warped with
    a z-buffer, so each right pixel sees the nearest surface) and the left pixels the right camera
    cannot see (occluded by the block)."""
    left = np.full((H, W), BACKGROUND, dtype=np.float32)
    left[:, FG_START:FG_END] = FOREGROUND
    right = np.zeros((H, W), dtype=np.float32)
    for x in range(W):
        target = x - int(left[0, x])
        if target >= 0:
            right[:, target] = np.maximum(right[:, target], left[:, x])
    occluded = np.zeros((H, W), dtype=bool)
    for x in range(W):
        target = x - int(left[0, x])
        occluded[:, x] = target >= 0 and right[0, target] != left[0, x]
    return left, right, occluded


def test_synthetic_scene_has_an_occluded_strip():
    _, _, occluded = _scene()
    # background pixels just left of the block map under it: FG − BG = 6 columns
    assert occluded[0].sum() == FOREGROUND - BACKGROUND
    assert occluded[0, FG_START - 6:FG_START].all()


def test_lrc_rejects_exactly_the_occluded_strip_and_the_border():
    left, right, occluded = _scene()
    discrepancy = lrc_discrepancy(left, right)
    keep = lrc_mask(discrepancy, 1.0)
    border = np.arange(W)[None, :].repeat(H, 0) < left  # matches outside the right image
    np.testing.assert_array_equal(keep, ~occluded & ~border)
    assert np.isinf(discrepancy[border]).all()
    np.testing.assert_allclose(discrepancy[occluded], FOREGROUND - BACKGROUND)
    assert (discrepancy[keep] == 0).all()


def test_warp_marks_holes_as_nan():
    left, right, _ = _scene()
    right[:, 10] = 0
    warped = warp_right_to_left(right, left)
    assert np.isnan(warped[:, 12]).all()  # x − d_L = 10, a hole
    assert np.isnan(warped[:, 0]).all()  # outside the image


class EncodedStereo(nn.Module):
    """Disparity = 64·red of whatever image it is given as the left view."""

    config: ClassVar[dict] = {}

    def forward(self, left: torch.Tensor, right: torch.Tensor) -> dict[str, torch.Tensor]:
        disparity = left[:, 0] * 64
        return {"disparity": disparity, "uncertainty": torch.zeros_like(disparity), "disparity_unrefined": disparity}


def test_network_lrc_predicts_the_right_view_on_the_mirrored_pair():
    left_disp, right_disp, occluded = _scene()
    left = np.zeros((H, W, 3), np.float32)
    right = np.zeros((H, W, 3), np.float32)
    left[..., 0], right[..., 0] = left_disp / 64, right_disp / 64
    result = network_lrc(Checkpoint(stereo=EncodedStereo()), left, right, "cpu")
    np.testing.assert_allclose(result.disparity, left_disp, atol=1e-5)
    np.testing.assert_allclose(result.right_disparity, right_disp, atol=1e-5)
    keep = lrc_mask(result.discrepancy)
    assert not keep[occluded].any() and keep[:, FG_START:].all()
    # A left view the caller already predicted is reused: only the mirrored pass runs.
    reused = network_lrc(Checkpoint(stereo=EncodedStereo()), left, right, "cpu", left_disparity=left_disp + 1.0)
    np.testing.assert_allclose(reused.disparity, left_disp + 1.0)
    np.testing.assert_allclose(reused.right_disparity, right_disp, atol=1e-5)


def _textured_pair(disparity: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(0)
    texture = cv2.GaussianBlur(rng.random((64, 160 + disparity), dtype=np.float32), (3, 3), 0.8)
    texture = (texture - texture.min()) / (texture.max() - texture.min())
    left = np.repeat(texture[:, :160, None], 3, axis=2)
    right = np.repeat(texture[:, disparity:disparity + 160, None], 3, axis=2)  # left(x) = right(x − d)
    return left, right


def test_sgbm_recovers_a_known_shift():
    left, right = _textured_pair(7)
    result = sgbm_disparity(left, right, num_disparities=32, block_size=5)
    interior = (slice(8, -8), slice(40, -8))  # SGBM leaves the first num_disparities columns empty
    recovered = result.disparity[interior]
    assert (recovered > 0).mean() > 0.95
    assert np.median(recovered) == pytest.approx(7.0, abs=0.25)
    assert (np.abs(recovered - 7) <= 1)[recovered > 0].mean() > 0.95
    # the right view's SGBM margin is on its right-hand side (it was matched mirrored)
    both = (slice(8, -8), slice(40, -40))
    assert np.median(result.right_disparity[both]) == pytest.approx(7.0, abs=0.25)
    assert lrc_mask(result.discrepancy)[both].mean() > 0.9


def test_sgbm_parameters_are_checked():
    left, right = _textured_pair(3)
    with pytest.raises(ConfigError, match="multiple of 16"):
        sgbm_disparity(left, right, num_disparities=50)
    with pytest.raises(ConfigError, match="odd"):
        sgbm_disparity(left, right, block_size=4)
    with pytest.raises(ConfigError, match="mode"):
        sgbm_disparity(left, right, mode="fast")
