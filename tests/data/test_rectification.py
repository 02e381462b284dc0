"""The rectification check: the median vertical offset of matched ORB features, in input pixels."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from skimage import data as skdata

from ucfnet.data.rectification import MAX_ROW_OFFSET_PX, row_alignment


@pytest.fixture(scope="module")
def motorcycle() -> tuple[np.ndarray, np.ndarray]:
    left, right, _ = skdata.stereo_motorcycle()
    return left.astype(np.float32) / 255, right.astype(np.float32) / 255


def _shifted(image: np.ndarray, rows: float, zoom: float = 1.0) -> np.ndarray:
    image = cv2.resize(image, None, fx=zoom, fy=zoom) if zoom != 1.0 else image
    return cv2.warpAffine(image, np.float32([[1, 0, 0], [0, 1, rows]]), (image.shape[1], image.shape[0]))


def test_a_rectified_pair_lines_up(motorcycle) -> None:
    alignment = row_alignment(*motorcycle)
    assert alignment.rectified and alignment.offset_px <= 0.5 and alignment.matches > 100


@pytest.mark.parametrize("zoom", [1.0, 2.5])  # 2.5: a 1852-px camera, matched downscaled
def test_rows_off_by_three_pixels_are_flagged_in_input_pixels(motorcycle, zoom: float) -> None:
    left, right = motorcycle
    left = cv2.resize(left, None, fx=zoom, fy=zoom) if zoom != 1.0 else left
    alignment = row_alignment(left, _shifted(right, 3.0, zoom))
    assert not alignment.rectified
    assert alignment.offset_px == pytest.approx(3.0, abs=0.75) and alignment.offset_px > MAX_ROW_OFFSET_PX


def test_a_textureless_pair_cannot_be_judged_and_passes() -> None:
    flat = np.full((64, 96, 3), 0.5, dtype=np.float32)
    alignment = row_alignment(flat, flat)
    assert alignment.offset_px is None and alignment.rectified
