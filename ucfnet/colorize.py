"""Colourised disparity, error and uncertainty maps (uint8 RGB) for `ucfnet infer` and the report.

Each map uses a perceptually uniform matplotlib colormap whose low end is not black, so black is
free to mean "no value" (invalid disparity, no ground truth, non-finite uncertainty).
"""

from __future__ import annotations

import os
from functools import cache

import cv2
import numpy as np

from ucfnet.io.atomic import atomic_write_bytes
from ucfnet.metrics import valid_ground_truth

DISPARITY_COLORMAP = "viridis"
ERROR_COLORMAP = "plasma"
UNCERTAINTY_COLORMAP = "cividis"


@cache
def _lookup_table(name: str) -> np.ndarray:
    # Imported here: matplotlib is slow to import and only the colour maps need it.
    from matplotlib import colormaps

    return np.round(colormaps[name](np.linspace(0.0, 1.0, 256))[:, :3] * 255).astype(np.uint8)


def _apply(values: np.ndarray, valid: np.ndarray, upper: float | None, colormap: str) -> np.ndarray:
    """Map ``values`` in [0, upper] to RGB through ``colormap``; pixels outside ``valid`` are black."""
    values = np.asarray(values, dtype=np.float32)
    if values.ndim != 2:
        raise ValueError(f"expected an HxW map, got shape {values.shape}")
    if upper is None:
        upper = float(values[valid].max()) if valid.any() else 1.0
    scale = 255.0 / upper if upper > 0 else 0.0
    index = np.clip(np.where(valid, values, 0) * scale, 0, 255).astype(np.uint8)
    image = _lookup_table(colormap)[index]
    image[~valid] = 0
    return image


def colorize_disparity(disparity: np.ndarray, max_disp: float | None = None) -> np.ndarray:
    """H×W×3 uint8 RGB of a disparity map; ``max_disp`` (default: the largest valid value) maps to
    the bright end; invalid pixels (≤ 0 or non-finite) are black."""
    disparity = np.asarray(disparity, dtype=np.float32)
    return _apply(disparity, valid_ground_truth(disparity), max_disp, DISPARITY_COLORMAP)


def colorize_error(
    prediction: np.ndarray, ground_truth: np.ndarray, max_error: float = 5.0
) -> np.ndarray:
    """H×W×3 uint8 RGB of |prediction − ground truth| clipped at ``max_error`` pixels; pixels
    without valid ground truth are black."""
    prediction = np.asarray(prediction, dtype=np.float32)
    ground_truth = np.asarray(ground_truth, dtype=np.float32)
    if prediction.shape != ground_truth.shape:
        raise ValueError(f"prediction shape {prediction.shape} differs from ground truth {ground_truth.shape}")
    valid = valid_ground_truth(ground_truth)
    error = np.abs(np.nan_to_num(prediction, nan=0.0, posinf=0.0, neginf=0.0) - np.where(valid, ground_truth, 0))
    return _apply(error, valid, max_error, ERROR_COLORMAP)


def colorize_uncertainty(uncertainty: np.ndarray, max_value: float | None = None) -> np.ndarray:
    """H×W×3 uint8 RGB of an uncertainty map (σ in pixels, or an area probability with
    ``max_value=1``); the default upper end is the 99th percentile so a few huge σ do not wash the
    map out; non-finite pixels are black."""
    uncertainty = np.asarray(uncertainty, dtype=np.float32)
    valid = np.isfinite(uncertainty)
    if max_value is None and valid.any():
        max_value = float(np.percentile(uncertainty[valid], 99))
    return _apply(uncertainty, valid, max_value, UNCERTAINTY_COLORMAP)


def write_png(path: str | os.PathLike[str], image: np.ndarray) -> None:
    """Write an H×W×3 RGB (or H×W grey) uint8 image as PNG, atomically."""
    image = np.asarray(image)
    if image.dtype != np.uint8 or image.ndim not in (2, 3) or (image.ndim == 3 and image.shape[2] != 3):
        raise ValueError(f"write_png expects uint8 HxW or HxWx3, got {image.dtype} {image.shape}")
    if image.ndim == 3:
        image = cv2.cvtColor(image, cv2.COLOR_RGB2BGR)
    ok, encoded = cv2.imencode(".png", image)
    if not ok:
        raise OSError(f"could not encode PNG for {path}")
    atomic_write_bytes(path, encoded.tobytes())
