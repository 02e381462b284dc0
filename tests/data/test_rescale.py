"""Seeing a pair at another scale: sizes, images, dense and sparse disparity maps."""

from __future__ import annotations

import numpy as np
import pytest

from ucfnet.data.rescale import (
    disparity_to_input,
    resize_image,
    resize_map,
    scaled_size,
    sparse_disparity_at_scale,
    sparse_disparity_to_input,
)
from ucfnet.errors import InvalidInputError


def test_scaled_size_rounds_and_refuses_scales_outside_zero_one() -> None:
    assert scaled_size(1110, 1280, 0.25) == (278, 320)
    assert scaled_size(3, 3, 0.01) == (1, 1)
    for bad in (0.0, -0.5, 1.5):
        with pytest.raises(InvalidInputError, match="scale"):
            scaled_size(10, 10, bad)


def test_scale_one_returns_every_input_unchanged() -> None:
    image = np.random.default_rng(0).random((6, 9, 3), dtype=np.float32)
    disparity = image[..., 0]
    assert resize_image(image, 1.0) is image
    assert disparity_to_input(disparity, (6, 9), 1.0) is disparity
    assert sparse_disparity_at_scale(disparity, 1.0) is disparity
    assert sparse_disparity_to_input(disparity, (6, 9), 1.0) is disparity


def test_a_dense_disparity_comes_back_at_the_input_size_divided_by_the_scale() -> None:
    seen = np.full((5, 8), 12.0, dtype=np.float32)
    back = disparity_to_input(seen, (20, 32), 0.25)
    assert back.shape == (20, 32) and back.dtype == np.float32
    np.testing.assert_allclose(back, 48.0)
    area = resize_map(np.full((5, 8), 0.3, dtype=np.float32), (20, 32))
    np.testing.assert_allclose(area, 0.3, rtol=1e-6)


def test_sparse_labels_keep_their_holes_and_scale_their_values() -> None:
    labels = np.zeros((40, 60), dtype=np.float32)
    labels[::2, ::2] = 100.0
    seen = sparse_disparity_at_scale(labels, 0.5)
    assert seen.shape == (20, 30)
    assert set(np.unique(seen)) <= {0.0, 50.0}  # never a blend of a label and a hole
    discrepancy = np.full((20, 30), np.inf, dtype=np.float32)
    discrepancy[0, 0] = 0.5
    back = sparse_disparity_to_input(discrepancy, (40, 60), 0.5)
    assert back.shape == (40, 60) and np.isinf(back).mean() > 0.99 and back[0, 0] == 1.0
