"""Surface textures of the synthetic domains: photographs shipped with scikit-image and procedural families.

Photographs are read once per process (``functools.cache``) and resized so their longest side is
at most :data:`PHOTO_MAX_SIDE`. Procedural textures are :data:`PROCEDURAL_SIZE` squares drawn from
the generator they are given, so a scene stays reproducible from its own generator.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence

import cv2
import numpy as np
from skimage import data as skdata

#: longest side photographs are resized to before use as textures
PHOTO_MAX_SIDE = 512
PROCEDURAL_SIZE = 256
PROCEDURAL_FAMILIES = ("noise", "stripes", "checker", "plasma", "dots", "waves", "cells", "rings")


@functools.cache
def photo(name: str) -> np.ndarray:
    """scikit-image's photograph ``name`` as float32 RGB in [0, 1] (gray and binary images repeated)."""
    image = getattr(skdata, name)()
    if image.dtype == bool:
        image = image.astype(np.uint8) * 255
    image = image.astype(np.float32) / (255.0 if image.max() > 1 else 1.0)
    if image.ndim == 2:
        image = np.repeat(image[..., None], 3, axis=2)
    image = np.ascontiguousarray(image[..., :3])
    scale = PHOTO_MAX_SIDE / max(image.shape[:2])
    if scale < 1:
        image = cv2.resize(image, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
    return image


def _colours(rng: np.random.Generator, n: int) -> np.ndarray:
    return rng.uniform(0.0, 1.0, size=(n, 3)).astype(np.float32)


def _blend(weight: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return (weight[..., None] * a + (1.0 - weight[..., None]) * b).astype(np.float32)


def _normalise(x: np.ndarray) -> np.ndarray:
    lo, hi = float(x.min()), float(x.max())
    return ((x - lo) / max(hi - lo, 1e-6)).astype(np.float32)


def _cells(rng: np.random.Generator, n: int) -> np.ndarray:
    """Voronoi cells of random colours with darker borders (a nearest-seed map)."""
    count = int(rng.integers(12, 60))
    seeds = rng.uniform(0, n, size=(count, 2)).astype(np.float32)
    ys, xs = np.mgrid[0:n, 0:n].astype(np.float32)
    distance = (xs[..., None] - seeds[:, 0]) ** 2 + (ys[..., None] - seeds[:, 1]) ** 2
    nearest = np.argmin(distance, axis=2)
    two = np.sqrt(np.partition(distance, 1, axis=2)[..., :2])
    gap = two[..., 1] - two[..., 0]
    border = np.clip(gap / 3.0, 0.3, 1.0)[..., None]
    return (_colours(rng, count)[nearest] * border).astype(np.float32)


def procedural(rng: np.random.Generator, family: str) -> np.ndarray:
    """One :data:`PROCEDURAL_SIZE` square texture of ``family`` (one of :data:`PROCEDURAL_FAMILIES`)."""
    n = PROCEDURAL_SIZE
    ys, xs = np.mgrid[0:n, 0:n].astype(np.float32)
    c0, c1 = _colours(rng, 2)
    if family == "noise":
        noise = rng.normal(size=(n, n, 3)).astype(np.float32)
        sigma = float(rng.uniform(0.6, 3.0))
        texture = _normalise(cv2.GaussianBlur(noise, (0, 0), sigma))
        return (0.5 * texture + 0.5 * _blend(_normalise(noise[..., 0]), c0, c1)).astype(np.float32)
    if family == "stripes":
        angle, period = rng.uniform(0, math.pi), rng.uniform(4, 24)
        phase = (xs * math.cos(angle) + ys * math.sin(angle)) * (2 * math.pi / period)
        weight = 0.5 + 0.5 * np.sin(phase)
        return _blend(weight, c0, c1) + rng.normal(0, 0.03, (n, n, 3)).astype(np.float32)
    if family == "checker":
        cell = int(rng.integers(4, 24))
        weight = (((xs // cell) + (ys // cell)) % 2).astype(np.float32)
        return _blend(weight, c0, c1) + rng.normal(0, 0.03, (n, n, 3)).astype(np.float32)
    if family == "plasma":
        # 1/f fractal noise: octaves of upsampled random grids, amplitude halving per octave.
        plasma = np.zeros((n, n, 3), np.float32)
        for octave in range(1, 7):
            grid = rng.normal(size=(2 ** octave, 2 ** octave, 3)).astype(np.float32)
            plasma += cv2.resize(grid, (n, n), interpolation=cv2.INTER_CUBIC) / 2 ** octave
        return _normalise(plasma)
    if family == "dots":
        texture = np.empty((n, n, 3), np.float32)
        texture[:] = c0
        count = int(rng.integers(40, 160))
        centres = rng.integers(0, n, size=(count, 2))
        radii = rng.integers(2, 14, size=count)
        for (cx, cy), radius, colour in zip(centres, radii, _colours(rng, count)):
            cv2.circle(texture, (int(cx), int(cy)), int(radius), colour.tolist(), -1, cv2.LINE_AA)
        return texture
    if family == "waves":
        field = np.zeros((n, n), np.float32)
        for _ in range(3):
            angle, period = rng.uniform(0, math.pi), rng.uniform(6, 40)
            field += np.sin((xs * math.cos(angle) + ys * math.sin(angle)) * (2 * math.pi / period))
        return _blend(_normalise(field), c0, c1)
    if family == "cells":
        return _cells(rng, n) + rng.normal(0, 0.02, (n, n, 3)).astype(np.float32)
    if family == "rings":
        cx, cy = rng.uniform(-n / 2, 1.5 * n, size=2)
        period = rng.uniform(5, 30)
        radius = np.sqrt((xs - cx) ** 2 + (ys - cy) ** 2)
        weight = 0.5 + 0.5 * np.sin(radius * (2 * math.pi / period) + rng.uniform(0, 2 * math.pi))
        return _blend(weight, c0, c1) + rng.normal(0, 0.03, (n, n, 3)).astype(np.float32)
    raise ValueError(f"unknown procedural texture family {family!r}")


def random_texture(rng: np.random.Generator, photos: Sequence[str], families: Sequence[str],
                   photo_probability: float, tint: bool) -> np.ndarray:
    """A photograph of ``photos`` with probability ``photo_probability`` (tinted if asked), else a procedural one."""
    if rng.uniform() < photo_probability:
        image = photo(str(rng.choice(photos)))
        if tint:
            image = image * rng.uniform(0.4, 1.0, size=3).astype(np.float32)
        return image
    return np.clip(procedural(rng, str(rng.choice(families))), 0.0, 1.0)


def texture_affine(rng: np.random.Generator, texture: np.ndarray) -> np.ndarray:
    """Random rotation, scale and offset from image coordinates into a texture."""
    angle, scale = rng.uniform(-math.pi, math.pi), math.exp(rng.uniform(math.log(0.5), math.log(2.0)))
    cos, sin = math.cos(angle) * scale, math.sin(angle) * scale
    offset = rng.uniform(0, 1, size=2) * np.array(texture.shape[1::-1])
    return np.array([[cos, -sin, offset[0]], [sin, cos, offset[1]]], dtype=np.float64)
