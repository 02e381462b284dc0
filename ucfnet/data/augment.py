"""Training augmentations: random crops and the paper's asymmetric chromatic and occlusion augments.

UCFNet (Sec. 5) trains with HSMNet's *asymmetric chromatic augmentation* (brightness, contrast,
gamma and per-channel colour gains drawn independently for the left and the right image) and
*asymmetric occlusion* (a random rectangle of the right image replaced by its mean colour, so the
network learns to fall back on context where a match is hidden). All functions take an explicit
``numpy.random.Generator`` so a sample is a pure function of (seed, epoch, index).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


@dataclass(frozen=True)
class AugmentConfig:
    """Ranges of the photometric and occlusion augmentations (uniformly sampled)."""

    brightness: tuple[float, float] = (0.5, 2.0)
    contrast: tuple[float, float] = (0.8, 1.2)
    gamma: tuple[float, float] = (0.8, 1.2)
    colour_gain: tuple[float, float] = (0.9, 1.1)
    occlusion_probability: float = 0.5
    #: side lengths (pixels) of the occluding rectangle, clipped to the crop
    occlusion_size: tuple[int, int] = (50, 100)


def pad_to(array: np.ndarray, height: int, width: int) -> np.ndarray:
    """Zero-pad ``array`` at the bottom and right to at least ``height``×``width``."""
    pad_h, pad_w = max(0, height - array.shape[0]), max(0, width - array.shape[1])
    if not pad_h and not pad_w:
        return array
    padding = [(0, pad_h), (0, pad_w)] + [(0, 0)] * (array.ndim - 2)
    return np.pad(array, padding)


def random_crop(rng: np.random.Generator, crop_hw: tuple[int, int],
                *arrays: np.ndarray) -> tuple[np.ndarray, ...]:
    """The same random ``crop_hw`` window of every array (padded with zeros when smaller)."""
    crop_h, crop_w = crop_hw
    padded = [pad_to(a, crop_h, crop_w) for a in arrays]
    height, width = padded[0].shape[:2]
    top = int(rng.integers(0, height - crop_h + 1))
    left = int(rng.integers(0, width - crop_w + 1))
    return tuple(np.ascontiguousarray(a[top:top + crop_h, left:left + crop_w]) for a in padded)


def chromatic(rng: np.random.Generator, image: np.ndarray, config: AugmentConfig) -> np.ndarray:
    """One image's photometric change: gamma, contrast about the mean, brightness, colour gains."""
    image = np.clip(image, 0.0, 1.0) ** rng.uniform(*config.gamma)
    mean = image.mean()
    image = mean + (image - mean) * rng.uniform(*config.contrast)
    image = image * rng.uniform(*config.brightness)
    image = image * rng.uniform(*config.colour_gain, size=3)
    return np.clip(image, 0.0, 1.0).astype(np.float32)


def asymmetric_chromatic(rng: np.random.Generator, left: np.ndarray, right: np.ndarray,
                         config: AugmentConfig) -> tuple[np.ndarray, np.ndarray]:
    """Independent photometric changes for the two views (the stereo pair no longer matches exactly)."""
    return chromatic(rng, left, config), chromatic(rng, right, config)


def asymmetric_occlusion(rng: np.random.Generator, right: np.ndarray, config: AugmentConfig) -> np.ndarray:
    """With probability ``occlusion_probability`` fill a random rectangle of ``right`` with its mean colour."""
    if rng.uniform() >= config.occlusion_probability:
        return right
    height, width = right.shape[:2]
    size_h = min(height, int(rng.integers(config.occlusion_size[0], config.occlusion_size[1] + 1)))
    size_w = min(width, int(rng.integers(config.occlusion_size[0], config.occlusion_size[1] + 1)))
    top = int(rng.integers(0, height - size_h + 1))
    left = int(rng.integers(0, width - size_w + 1))
    right = right.copy()
    right[top:top + size_h, left:left + size_w] = right.reshape(-1, right.shape[2]).mean(axis=0)
    return right


def augment_pair(rng: np.random.Generator, left: np.ndarray, right: np.ndarray,
                 config: AugmentConfig) -> tuple[np.ndarray, np.ndarray]:
    """The full training augmentation of a (cropped) pair; geometry and disparity are unchanged."""
    left, right = asymmetric_chromatic(rng, left, right, config)
    return left, asymmetric_occlusion(rng, right, config)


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
