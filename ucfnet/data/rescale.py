"""Seeing a pair at another scale: images resized, disparity maps brought back with their values.

A dataset's ``scale`` S (its spec's ``?scale=S``, :mod:`ucfnet.data.specs`) is the factor the
network sees its images resized by. A disparity at scale S is S times the disparity at the input
resolution, so maps predicted at S are resized back to the input's size and divided by S; maps in
pixels of disparity (σ) likewise, maps without a unit (U_area) are only resized. Scale 1 is the
identity everywhere and returns its input unchanged, so unscaled runs are bit-for-bit as before.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING

import cv2
import numpy as np

from ucfnet.errors import DatasetError, InvalidInputError

if TYPE_CHECKING:
    from ucfnet.data.pairs import StereoPair

#: the smallest image side the stereo network takes: its coarsest feature level is 1/32 of the
#: input (cost volumes at 1/8, 1/16 and 1/32), so a side below 32 px has no pixel there
MIN_INPUT_SIDE = 32


def scaled_size(height: int, width: int, scale: float) -> tuple[int, int]:
    """(height, width) of an image of ``height`` × ``width`` seen at ``scale`` (at least 1 × 1)."""
    if not 0 < scale <= 1:
        raise InvalidInputError(f"scale={scale}: expected 0 < scale <= 1")
    return max(1, round(height * scale)), max(1, round(width * scale))


def check_scale_fits(pairs: Sequence[StereoPair], what: str) -> None:
    """Refuse a scale at which a pair's image would fall below the network's smallest input
    (:data:`MIN_INPUT_SIDE` px a side): one :class:`DatasetError` that names ``what`` (the spec or
    the flag), the image and the smallest scale that fits it. The command line and the stages
    (:mod:`ucfnet.runtime.datasets`) both check with this."""
    for pair in pairs:
        side = min(pair.height, pair.width)
        if pair.scale == 1.0 or side * pair.scale >= MIN_INPUT_SIDE:
            continue
        height, width = scaled_size(pair.height, pair.width, pair.scale)
        fit = (f"the smallest scale for it is {math.ceil(MIN_INPUT_SIDE / side * 1e4) / 1e4:g}"
               if side >= MIN_INPUT_SIDE else "the image itself is smaller than that")
        raise DatasetError(f"{what}: the {pair.width}x{pair.height} image {pair.left} would be {width}x{height} px,"
                           f" below the network's smallest input of {MIN_INPUT_SIDE} px a side; {fit}")


def resize_image(image: np.ndarray, scale: float) -> np.ndarray:
    """An H×W(×C) image resized by ``scale`` (area averaging, as a camera's coarser sensor would)."""
    if scale == 1.0:
        return image
    height, width = scaled_size(image.shape[0], image.shape[1], scale)
    return cv2.resize(image, (width, height), interpolation=cv2.INTER_AREA)


def disparity_to_input(disparity: np.ndarray, size: tuple[int, int], scale: float) -> np.ndarray:
    """A dense disparity (or σ, in pixels) predicted at ``scale`` as a map of ``size`` (H, W) at the
    input resolution: bilinearly resized, values divided by ``scale``."""
    if scale == 1.0:
        return disparity
    return (resize_map(disparity, size) / np.float32(scale)).astype(np.float32)


def resize_map(values: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """A dense unitless map (U_area) resized bilinearly to ``size`` (H, W)."""
    if values.shape[:2] == tuple(size):
        return values
    return cv2.resize(values, (size[1], size[0]), interpolation=cv2.INTER_LINEAR).astype(values.dtype)


def sparse_disparity_at_scale(disparity: np.ndarray, scale: float) -> np.ndarray:
    """A sparse disparity (labels, ground truth; 0 = none) at the input resolution, seen at ``scale``:
    nearest-pixel resized (never blending a label with a hole), values times ``scale``."""
    if scale == 1.0:
        return disparity
    height, width = scaled_size(disparity.shape[0], disparity.shape[1], scale)
    resized = cv2.resize(disparity, (width, height), interpolation=cv2.INTER_NEAREST)
    return (resized * np.float32(scale)).astype(np.float32)


def sparse_disparity_to_input(disparity: np.ndarray, size: tuple[int, int], scale: float) -> np.ndarray:
    """A map with holes (SGBM's disparity, 0 = hole; its LRC discrepancy, inf = unchecked) made at
    ``scale`` as a map of ``size`` (H, W): nearest-pixel resized, values divided by ``scale``."""
    if scale == 1.0:
        return disparity
    resized = cv2.resize(disparity, (size[1], size[0]), interpolation=cv2.INTER_NEAREST)
    return (resized / np.float32(scale)).astype(np.float32)
