"""Training augmentations: random crops and the paper's asymmetric chromatic and occlusion augments.

UCFNet (Sec. 5) trains with HSMNet's *asymmetric chromatic augmentation* (brightness, contrast,
gamma and per-channel colour gains drawn independently for the left and the right image) and
*asymmetric occlusion* (a random rectangle of the right image replaced by its mean colour, so the
network learns to fall back on context where a match is hidden). All functions take an explicit
``numpy.random.Generator`` so a sample is a pure function of (seed, epoch, index).
"""

from __future__ import annotations

from dataclasses import dataclass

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
