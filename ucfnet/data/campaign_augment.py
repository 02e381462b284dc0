"""The pre-training campaign's augmentation, after RAFT-Stereo's and CREStereo's augmentors.

Beside the paper's augmentation (:mod:`ucfnet.data.augment`, which the pipeline's stages use): a
random scale and stretch of both views, a small vertical shift and rotation of the right view, the
asymmetric colour and gamma jitter, an occlusion eraser on the right view, noise and blur. Every
function takes an explicit ``numpy.random.Generator``, so a sample is a pure function of its seed.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ucfnet.data.augment import AugmentConfig, asymmetric_chromatic


@dataclass(frozen=True)
class GeneralisingAugment:
    """The pre-training campaign's augmentation, after RAFT-Stereo's and CREStereo's augmentors.

    Applied to a rendered pair before cropping (scale) and after it (the rest): a random scale and
    stretch of both views (disparity scaled with the horizontal factor), a small vertical shift and
    rotation of the right view alone (imperfect rectification), asymmetric colour and gamma jitter,
    an occlusion eraser on the right view, Gaussian noise and blur.
    """

    #: log2 range of the common scale, and of the extra horizontal stretch
    log2_scale: tuple[float, float] = (-0.2, 0.4)
    log2_stretch: tuple[float, float] = (-0.2, 0.2)
    scale_probability: float = 0.8
    chromatic: AugmentConfig = AugmentConfig(brightness=(0.7, 1.35), contrast=(0.75, 1.25), gamma=(0.75, 1.33),
                                             colour_gain=(0.85, 1.15), occlusion_probability=0.0)
    #: the right view's vertical shift (px) and rotation (degrees), with this probability
    right_shift_px: float = 1.0
    right_rotation_deg: float = 0.1
    right_geometry_probability: float = 0.5
    #: CREStereo's eraser: 1-3 rectangles of the right view filled with its mean colour
    eraser_probability: float = 0.5
    eraser_size: tuple[int, int] = (20, 90)
    noise_sigma: tuple[float, float] = (0.0, 0.02)
    noise_probability: float = 0.5
    blur_sigma: tuple[float, float] = (0.3, 1.2)
    blur_probability: float = 0.3


def scale_factors(rng: np.random.Generator, config: GeneralisingAugment) -> tuple[float, float]:
    """(horizontal, vertical) resize factors of one sample; (1, 1) when the sample is not rescaled."""
    if rng.uniform() >= config.scale_probability:
        return 1.0, 1.0
    scale = 2.0 ** rng.uniform(*config.log2_scale)
    stretch = 2.0 ** rng.uniform(*config.log2_stretch)
    return float(scale * stretch), float(scale)


def rescale_pair(left: np.ndarray, right: np.ndarray, disparity: np.ndarray,
                 size_hw: tuple[int, int]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Resize a pair to ``size_hw``; the disparity is resized nearest-pixel and multiplied by the
    horizontal resize factor."""
    height, width = size_hw
    fx = np.float32(width / disparity.shape[1])
    left = cv2.resize(left, (width, height), interpolation=cv2.INTER_LINEAR)
    right = cv2.resize(right, (width, height), interpolation=cv2.INTER_LINEAR)
    disparity = cv2.resize(disparity, (width, height), interpolation=cv2.INTER_NEAREST) * fx
    return left, right, disparity


def _right_geometry(rng: np.random.Generator, right: np.ndarray, config: GeneralisingAugment) -> np.ndarray:
    height, width = right.shape[:2]
    angle = rng.uniform(-config.right_rotation_deg, config.right_rotation_deg)
    matrix = cv2.getRotationMatrix2D((width / 2, height / 2), angle, 1.0)
    matrix[1, 2] += rng.uniform(-config.right_shift_px, config.right_shift_px)
    return cv2.warpAffine(right, matrix, (width, height), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT_101)


def _eraser(rng: np.random.Generator, right: np.ndarray, config: GeneralisingAugment) -> np.ndarray:
    height, width = right.shape[:2]
    right = right.copy()
    mean = right.reshape(-1, right.shape[2]).mean(axis=0)
    for _ in range(int(rng.integers(1, 4))):
        size_h = min(height, int(rng.integers(*config.eraser_size, endpoint=True)))
        size_w = min(width, int(rng.integers(*config.eraser_size, endpoint=True)))
        top = int(rng.integers(0, height - size_h + 1))
        left = int(rng.integers(0, width - size_w + 1))
        right[top:top + size_h, left:left + size_w] = mean
    return right


def _degrade(rng: np.random.Generator, image: np.ndarray, config: GeneralisingAugment) -> np.ndarray:
    if rng.uniform() < config.blur_probability:
        image = cv2.GaussianBlur(image, (0, 0), rng.uniform(*config.blur_sigma))
    if rng.uniform() < config.noise_probability:
        image = image + rng.normal(0.0, rng.uniform(*config.noise_sigma), image.shape).astype(np.float32)
    return np.clip(image, 0.0, 1.0).astype(np.float32)


def generalising_augment(rng: np.random.Generator, left: np.ndarray, right: np.ndarray,
                         config: GeneralisingAugment) -> tuple[np.ndarray, np.ndarray]:
    """The photometric and right-view parts of :class:`GeneralisingAugment` (geometry of the left
    view and the disparity unchanged)."""
    left, right = asymmetric_chromatic(rng, left, right, config.chromatic)
    if rng.uniform() < config.right_geometry_probability:
        right = _right_geometry(rng, right, config)
    if rng.uniform() < config.eraser_probability:
        right = _eraser(rng, right, config)
    return _degrade(rng, left, config), _degrade(rng, right, config)
