"""Classical stereo as a confidence source: OpenCV StereoSGBM with a left-right check (LRC).

The pseudo-label generator of earlier adaptation work (Tonioni et al., ICCV 2017; Poggi et al.,
2021), here the ``sgbm`` label filters, the classical baseline of the evaluation and the
targets' disparity-range estimate (:mod:`ucfnet.data.target_checks`). It needs only images, so it
lives in ``data/``, below every room that uses it.
:func:`sgbm_disparity` returns the left-view disparity, the right-view disparity and the LRC
discrepancy ``|d_L(x) − d_R(x − d_L(x))|``, an uncertainty map (``inf`` where the check cannot be
made) that can be ranked in sparsification curves or thresholded with :func:`lrc_mask`.
"""

from __future__ import annotations

from typing import NamedTuple

import cv2
import numpy as np

from ucfnet.data.formats import read_image
from ucfnet.data.pairs import StereoPair
from ucfnet.data.rescale import resize_image, scaled_size, sparse_disparity_to_input
from ucfnet.errors import ConfigError

#: keep pixels whose two disparities agree within this many pixels
DEFAULT_LRC_THRESHOLD = 1.0

SGBM_MODES = {
    "sgbm": cv2.STEREO_SGBM_MODE_SGBM,
    "hh": cv2.STEREO_SGBM_MODE_HH,
    "sgbm_3way": cv2.STEREO_SGBM_MODE_SGBM_3WAY,
    "hh4": cv2.STEREO_SGBM_MODE_HH4,
}


class LRCResult(NamedTuple):
    """Left-view disparity (0 = hole), right-view disparity (0 = hole), LRC discrepancy (px, inf = unchecked)."""

    disparity: np.ndarray
    right_disparity: np.ndarray
    discrepancy: np.ndarray


def flip_columns(array: np.ndarray) -> np.ndarray:
    """The image mirrored left-right (a contiguous copy)."""
    return np.ascontiguousarray(array[:, ::-1])


def warp_right_to_left(right_disparity: np.ndarray, left_disparity: np.ndarray) -> np.ndarray:
    """Sample the right-view disparity at the left pixel's match ``x − d_L`` (nearest pixel);
    NaN where the match falls outside the image or either disparity is a hole."""
    left_disparity = np.asarray(left_disparity, dtype=np.float32)
    right_disparity = np.asarray(right_disparity, dtype=np.float32)
    if left_disparity.shape != right_disparity.shape or left_disparity.ndim != 2:
        raise ValueError(
            f"left and right disparity must be equal HxW maps, got {left_disparity.shape} and {right_disparity.shape}"
        )
    height, width = left_disparity.shape
    valid_left = np.isfinite(left_disparity) & (left_disparity > 0)
    # Nearest rather than linear sampling: interpolating across a depth edge invents disparities.
    column = np.rint(np.arange(width, dtype=np.float32)[None, :] - np.where(valid_left, left_disparity, 0))
    inside = valid_left & (column >= 0) & (column < width)
    rows = np.broadcast_to(np.arange(height)[:, None], (height, width))
    warped = np.full((height, width), np.nan, dtype=np.float32)
    warped[inside] = right_disparity[rows[inside], column[inside].astype(np.intp)]
    warped[~(np.isfinite(warped) & (warped > 0))] = np.nan
    return warped


def lrc_discrepancy(left_disparity: np.ndarray, right_disparity: np.ndarray) -> np.ndarray:
    """``|d_L(x) − d_R(x − d_L(x))|`` in pixels; ``inf`` where the check cannot be made."""
    warped = warp_right_to_left(right_disparity, left_disparity)
    discrepancy = np.abs(np.asarray(left_disparity, dtype=np.float32) - warped)
    return np.where(np.isfinite(discrepancy), discrepancy, np.inf).astype(np.float32)


def lrc_mask(discrepancy: np.ndarray, threshold: float = DEFAULT_LRC_THRESHOLD) -> np.ndarray:
    """Pixels that pass the left-right check: discrepancy ≤ ``threshold`` pixels."""
    return np.asarray(discrepancy) <= threshold


def _to_uint8(image: np.ndarray) -> np.ndarray:
    image = np.asarray(image)
    if image.dtype == np.uint8:
        return np.ascontiguousarray(image)
    return np.ascontiguousarray(np.round(np.clip(image, 0.0, 1.0) * 255.0).astype(np.uint8))


def sgbm_disparity(
    left: np.ndarray,
    right: np.ndarray,
    num_disparities: int = 64,
    block_size: int = 5,
    *,
    uniqueness_ratio: int = 0,
    speckle_window_size: int = 0,
    speckle_range: int = 2,
    pre_filter_cap: int = 63,
    mode: str = "hh",
    p1: int | None = None,
    p2: int | None = None,
) -> LRCResult:
    """OpenCV StereoSGBM on an RGB pair (float [0, 1] or uint8), both views, and their LRC.

    Defaults follow OpenCV's guidance for colour input, ``P1 = 8·3·b²`` and ``P2 = 32·3·b²``; the
    others were tuned on the Middlebury motorcycle pair (see docs/pseudo_labels.md). Holes
    (pixels SGBM leaves invalid) are 0 in both disparities.
    """
    if num_disparities <= 0 or num_disparities % 16:
        raise ConfigError(f"num_disparities={num_disparities} must be a positive multiple of 16 (OpenCV SGBM)")
    if block_size < 1 or block_size % 2 == 0:
        raise ConfigError(f"block_size={block_size} must be a positive odd number (OpenCV SGBM)")
    if mode not in SGBM_MODES:
        raise ConfigError(f"SGBM mode {mode!r} is unknown (expected one of {', '.join(SGBM_MODES)})")
    left8, right8 = _to_uint8(left), _to_uint8(right)
    if left8.shape != right8.shape:
        raise ConfigError(f"left image {left8.shape} and right image {right8.shape} differ in size")
    channels = 1 if left8.ndim == 2 else left8.shape[2]
    matcher = cv2.StereoSGBM_create(
        minDisparity=0, numDisparities=num_disparities, blockSize=block_size,
        P1=p1 if p1 is not None else 8 * channels * block_size**2,
        P2=p2 if p2 is not None else 32 * channels * block_size**2,
        disp12MaxDiff=-1,  # the explicit check below replaces OpenCV's internal one
        uniquenessRatio=uniqueness_ratio, speckleWindowSize=speckle_window_size,
        speckleRange=speckle_range, preFilterCap=pre_filter_cap, mode=SGBM_MODES[mode],
    )

    def run(first: np.ndarray, second: np.ndarray) -> np.ndarray:
        # SGBM returns fixed-point disparity × 16; invalid pixels are below minDisparity.
        disparity = matcher.compute(first, second).astype(np.float32) / 16.0
        disparity[disparity <= 0] = 0.0
        return disparity

    disparity = run(left8, right8)
    right_disparity = flip_columns(run(flip_columns(right8), flip_columns(left8)))
    return LRCResult(disparity, right_disparity, lrc_discrepancy(disparity, right_disparity))


def sgbm_at_scale(
    left: np.ndarray, right: np.ndarray, num_disparities: int, block_size: int, scale: float = 1.0,
) -> LRCResult:
    """:func:`sgbm_disparity` on the pair resized by ``scale`` (the scale its dataset is seen at, so
    ``num_disparities`` counts the network's pixels), returned at the input resolution: nearest-pixel
    resized (holes stay holes), disparities and discrepancy divided by ``scale``."""
    if scale == 1.0:
        return sgbm_disparity(left, right, num_disparities, block_size)
    seen = sgbm_disparity(resize_image(left, scale), resize_image(right, scale), num_disparities, block_size)
    size = left.shape[:2]
    return LRCResult(*(sparse_disparity_to_input(values, size, scale) for values in seen))


def check_sgbm_fits(pair: StereoPair, num_disparities: int, block_size: int) -> None:
    """OpenCV refuses (with an opaque message) images not wider than its disparity range: say so first."""
    width = scaled_size(pair.height, pair.width, pair.scale)[1]
    if width - num_disparities <= block_size // 2:
        raise ConfigError(
            f"sgbm.num_disparities={num_disparities} is too large for {pair.left} ({width} px wide"
            f"{'' if pair.scale == 1.0 else f' at scale {pair.scale:g}'}); SGBM needs width − num_disparities"
            " > block_size/2"
        )


def pair_sgbm(pair: StereoPair, num_disparities: int, block_size: int) -> LRCResult:
    """SGBM with its left-right check on one pair's images (read from disk), at the pair's scale."""
    check_sgbm_fits(pair, num_disparities, block_size)
    return sgbm_at_scale(read_image(pair.left), read_image(pair.right), num_disparities, block_size, pair.scale)
