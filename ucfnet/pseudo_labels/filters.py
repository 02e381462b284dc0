"""Uncertainty filters (paper §3.3): which predicted pixels become pseudo-labels.

Filters keep a predicted pixel when its uncertainty is below a threshold:

* ``pixel``: σ = √U_pixel < t (paper best t = 0.9),
* ``area``:  U_area < t (paper best t = 0.2).
"""

from __future__ import annotations

import numpy as np

from ucfnet.errors import ConfigError
from ucfnet.inference.store import Prediction
from ucfnet.metrics import disparity_metrics, valid_ground_truth

METHODS = ("pixel", "area")


def check_filter(method: str, threshold: float) -> None:
    if method not in METHODS:
        raise ConfigError(f"filter method {method!r} is unknown (expected one of {', '.join(METHODS)})")
    if not np.isfinite(threshold) or threshold <= 0:
        raise ConfigError(f"filter threshold {threshold!r} for method {method!r} must be a positive number")


def filter_uncertainty(prediction: Prediction, method: str) -> np.ndarray:
    """The uncertainty map a filter thresholds: σ for ``pixel``, the area probability for ``area``."""
    if method == "pixel":
        return prediction.sigma
    if method == "area":
        if prediction.area is None:
            raise ConfigError(
                "filter method 'area' needs an area-level uncertainty map, but the prediction has none"
                " (the checkpoint that made it has no area net); use method 'pixel' or train area_net"
            )
        return prediction.area
    raise ConfigError(f"filter method {method!r} is unknown (expected one of {', '.join(METHODS)})")


def keep_below(disparity: np.ndarray, uncertainty: np.ndarray, threshold: float) -> np.ndarray:
    """Pixels with a valid disparity (finite, > 0) whose uncertainty is below ``threshold``."""
    disparity = np.asarray(disparity)
    uncertainty = np.asarray(uncertainty)
    with np.errstate(invalid="ignore"):
        return valid_ground_truth(disparity) & np.isfinite(uncertainty) & (uncertainty < threshold)


def filter_mask(prediction: Prediction, method: str, threshold: float) -> np.ndarray:
    """Boolean H×W mask of the pixels the filter keeps as pseudo-labels."""
    check_filter(method, threshold)
    return keep_below(prediction.disparity, filter_uncertainty(prediction, method), threshold)


def label_from_prediction(prediction: Prediction, method: str, threshold: float) -> np.ndarray:
    """The sparse pseudo-label: float32 H×W, predicted disparity where kept, 0 = no label."""
    mask = filter_mask(prediction, method, threshold)
    return np.where(mask, prediction.disparity, 0).astype(np.float32)


def label_quality(label: np.ndarray, ground_truth: np.ndarray | None) -> dict[str, float]:
    """Density, and against ground truth (NaN without): EPE and D1 on labelled pixels, overlap.

    Works on any shape, so pooled (concatenated) pixels of many images give pooled figures.
    """
    label = np.asarray(label, dtype=np.float32)
    labelled = valid_ground_truth(label)
    quality = {"n_labelled": int(labelled.sum()), "density": float(labelled.mean()) if label.size else 0.0}
    nan = float("nan")
    if ground_truth is None:
        return {**quality, "label_epe": nan, "label_d1_all": nan, "overlap": nan}
    metrics = disparity_metrics(label, ground_truth, mask=labelled)
    n_valid_gt = int(valid_ground_truth(np.asarray(ground_truth, dtype=np.float32)).sum())
    overlap = metrics["n_pixels"] / n_valid_gt if n_valid_gt else nan
    return {**quality, "label_epe": metrics["epe"], "label_d1_all": metrics["d1_all"], "overlap": overlap}
