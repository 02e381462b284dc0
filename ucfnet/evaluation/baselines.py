"""Confidence baselines of the paper's ROC figure: left-right consistency (LRC) of our own network.

:func:`network_lrc` is the image-level LRC of the checkpoint's stereo network: the right-view
disparity comes from the horizontally flipped, swapped pair (right' = flip(left), left' = flip(right)).
The classical one, SGBM with the same check, is :func:`ucfnet.data.classical_stereo.sgbm_disparity`.
"""

from __future__ import annotations

import numpy as np
import torch

from ucfnet.data.classical_stereo import LRCResult, flip_columns, lrc_discrepancy
from ucfnet.inference.predictor import predict_pair
from ucfnet.io.checkpoints import Checkpoint


def network_lrc(
    checkpoint: Checkpoint, left: np.ndarray, right: np.ndarray, device: torch.device | str = "cpu",
    left_disparity: np.ndarray | None = None, scale: float = 1.0,
) -> LRCResult:
    """Image-level LRC of the checkpoint's stereo network: two forward passes, or one when the
    caller already has the left view's ``left_disparity`` from this checkpoint; both at ``scale``
    (the pair's dataset scale), the maps at the input resolution."""
    if left_disparity is None:
        left_disparity = predict_pair(checkpoint, left, right, device, with_area=False, scale=scale).disparity
    # Mirroring turns the right image into a "left" view whose matches lie to its right-hand side.
    mirrored = predict_pair(checkpoint, flip_columns(right), flip_columns(left), device, with_area=False,
                            scale=scale)
    right_disparity = flip_columns(mirrored.disparity)
    return LRCResult(left_disparity, right_disparity, lrc_discrepancy(left_disparity, right_disparity))




