"""Do a pair's rows line up? The median vertical offset of matched ORB features.

A rectified pair has every match on the same row in both views. :func:`row_alignment` detects
ORB features in both images (grayscale, downscaled so the longer side is at most
:data:`MATCH_SIDE` pixels: cheap on any camera), matches them with a brute-force Hamming matcher
kept by Lowe's ratio test (:data:`RATIO`), drops matches no stereo pair can make (the right
feature more than :data:`MAX_NEGATIVE_DISPARITY_PX` to the right of the left one) and takes the
median |Δy| of the rest, in input pixels. (Repetitive textures make cross-checked matches alone
stray by pixels on exactly rectified synthetic pairs; the ratio test and the sign keep them at 0.)
A pair whose median is above :data:`MAX_ROW_OFFSET_PX` is *unrectified*; the pipeline leaves such pairs out of training
unless their spec says ``unrectified=keep`` (:mod:`ucfnet.data.target_checks`). A pair
with fewer than :data:`MIN_MATCHES` matches (a textureless scene) cannot be judged and passes.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ucfnet.data.formats import read_image
from ucfnet.data.pairs import StereoPair
from ucfnet.data.rescale import resize_image

#: a median row offset above this many input pixels marks a pair unrectified
MAX_ROW_OFFSET_PX = 1.0
#: images are downscaled so their longer side is at most this many pixels before matching
MATCH_SIDE = 640
#: fewer kept matches than this and the offset is not judged
MIN_MATCHES = 12
#: Lowe's ratio: a match is kept when it is this much closer than the second best
RATIO = 0.75
#: a match whose right feature lies further right of the left one than this is no stereo match
MAX_NEGATIVE_DISPARITY_PX = 2.0
#: ORB features detected per image
ORB_FEATURES = 1500


@dataclass(frozen=True)
class RowAlignment:
    """The median vertical offset of a pair's matches (input pixels; None when too few matched)."""

    offset_px: float | None
    matches: int

    @property
    def rectified(self) -> bool:
        """Whether the rows line up within :data:`MAX_ROW_OFFSET_PX` (or could not be judged)."""
        return self.offset_px is None or self.offset_px <= MAX_ROW_OFFSET_PX


def _gray8(image: np.ndarray, factor: float) -> np.ndarray:
    gray = cv2.cvtColor(np.round(np.clip(image, 0.0, 1.0) * 255.0).astype(np.uint8), cv2.COLOR_RGB2GRAY)
    return resize_image(gray, factor)


def row_alignment(left: np.ndarray, right: np.ndarray) -> RowAlignment:
    """The :class:`RowAlignment` of two float RGB [0, 1] images of one size."""
    factor = min(1.0, MATCH_SIDE / max(left.shape[:2]))
    orb = cv2.ORB_create(nfeatures=ORB_FEATURES)
    left_points, left_descriptors = orb.detectAndCompute(_gray8(left, factor), None)
    right_points, right_descriptors = orb.detectAndCompute(_gray8(right, factor), None)
    if left_descriptors is None or right_descriptors is None:
        return RowAlignment(None, 0)
    candidates = cv2.BFMatcher(cv2.NORM_HAMMING).knnMatch(left_descriptors, right_descriptors, k=2)
    offsets = []
    for best, *second in candidates:
        if not second or best.distance >= RATIO * second[0].distance:
            continue
        (left_x, left_y), (right_x, right_y) = left_points[best.queryIdx].pt, right_points[best.trainIdx].pt
        if (left_x - right_x) / factor >= -MAX_NEGATIVE_DISPARITY_PX:
            offsets.append(abs(left_y - right_y) / factor)
    if len(offsets) < MIN_MATCHES:
        return RowAlignment(None, len(offsets))
    return RowAlignment(float(np.median(offsets)), len(offsets))


def pair_row_alignment(pair: StereoPair) -> RowAlignment:
    """The :class:`RowAlignment` of a pair's images (read from disk)."""
    return row_alignment(read_image(pair.left), read_image(pair.right))
