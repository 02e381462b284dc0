"""Depth from disparity (depth = f·B / d) and the Eigen et al. monocular depth metrics.

Conversions accept NumPy arrays or tensors and return the same kind; non-positive or non-finite
inputs map to 0 ("invalid", the project convention). The metrics follow the KITTI Eigen-split
protocol used by BTS, LapDepth and Monodepth2: ground truth in (min_depth, max_depth), predictions
clipped to [min_depth, max_depth], optional Garg crop, and per-image metrics averaged over images.
"""

from __future__ import annotations

import math
from collections.abc import Iterable

import numpy as np
import torch
from tqdm import tqdm

from ucfnet.errors import InvalidInputError
from ucfnet.metrics import _as_numpy
from ucfnet.models.inputs import check_same_shape

#: the Garg et al. crop of KITTI, as fractions of (height, height, width, width)
GARG_CROP = (0.40810811, 0.99189189, 0.03594771, 0.96405229)
DELTA_BASE = 1.25
METRIC_NAMES = ("abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3")

ArrayOrTensor = np.ndarray | torch.Tensor


def _check_calibration(focal: float, baseline: float) -> None:
    for name, value in (("focal", focal), ("baseline", baseline)):
        if not (math.isfinite(value) and value > 0):
            raise InvalidInputError(f"{name} must be a positive finite number, got {value!r}")


def _scaled_reciprocal(values: ArrayOrTensor, numerator: float, cap: float | None) -> ArrayOrTensor:
    """numerator / values where values are finite and > 0, else 0; optionally capped at ``cap``."""
    tensor = values if isinstance(values, torch.Tensor) else torch.from_numpy(np.asarray(values, np.float32))
    valid = torch.isfinite(tensor) & (tensor > 0)
    result = torch.where(valid, numerator / torch.where(valid, tensor, torch.ones_like(tensor)), 0.0)
    if cap is not None:
        result = result.clamp(max=cap)
    return result if isinstance(values, torch.Tensor) else result.numpy()


def disparity_to_depth(
    disparity: ArrayOrTensor, focal: float, baseline: float, max_depth: float | None = None
) -> ArrayOrTensor:
    """Depth f·B/d (units of ``baseline``) where d > 0, 0 elsewhere; capped at ``max_depth`` if given."""
    _check_calibration(focal, baseline)
    return _scaled_reciprocal(disparity, focal * baseline, max_depth)


def depth_to_disparity(depth: ArrayOrTensor, focal: float, baseline: float) -> ArrayOrTensor:
    """Disparity f·B/z in pixels where depth z > 0, 0 elsewhere."""
    _check_calibration(focal, baseline)
    return _scaled_reciprocal(depth, focal * baseline, None)


def garg_crop_mask(height: int, width: int) -> np.ndarray:
    """Boolean H×W mask of the Garg crop (rows 40.8–99.2 %, columns 3.6–96.4 % of the image)."""
    top, bottom = int(GARG_CROP[0] * height), int(GARG_CROP[1] * height)
    left, right = int(GARG_CROP[2] * width), int(GARG_CROP[3] * width)
    mask = np.zeros((height, width), dtype=bool)
    mask[top:bottom, left:right] = True
    return mask


def eigen_metrics(
    pred_depth: ArrayOrTensor,
    gt_depth: ArrayOrTensor,
    min_depth: float = 1e-3,
    max_depth: float | None = None,
    garg_crop: bool = False,
) -> dict[str, float]:
    """abs_rel, sq_rel, rmse, rmse_log, a1, a2, a3 (fractions) and n_pixels over valid ground truth.

    Valid: finite and in (min_depth, max_depth); inside the Garg crop when ``garg_crop``. NaN for
    every metric when no pixel is valid.
    """
    pred, gt = _as_numpy(pred_depth).astype(np.float64), _as_numpy(gt_depth).astype(np.float64)
    check_same_shape(pred_depth=pred, gt_depth=gt)
    if gt.ndim < 2:
        raise InvalidInputError(f"gt_depth must be (..., H, W), got shape {gt.shape}")
    valid = np.isfinite(gt) & (gt > min_depth)
    if max_depth is not None:
        valid &= gt < max_depth
    if garg_crop:
        valid &= garg_crop_mask(*gt.shape[-2:])
    if not valid.any():
        return {**dict.fromkeys(METRIC_NAMES, float("nan")), "n_pixels": 0}
    upper = np.inf if max_depth is None else max_depth
    gt = gt[valid]
    pred = np.clip(np.nan_to_num(pred[valid], nan=min_depth, posinf=upper), min_depth, upper)
    ratio = np.maximum(gt / pred, pred / gt)
    diff = pred - gt
    return {
        "abs_rel": float(np.mean(np.abs(diff) / gt)),
        "sq_rel": float(np.mean(diff**2 / gt)),
        "rmse": float(np.sqrt(np.mean(diff**2))),
        "rmse_log": float(np.sqrt(np.mean((np.log(pred) - np.log(gt)) ** 2))),
        "a1": float(np.mean(ratio < DELTA_BASE)),
        "a2": float(np.mean(ratio < DELTA_BASE**2)),
        "a3": float(np.mean(ratio < DELTA_BASE**3)),
        "n_pixels": int(valid.sum()),
    }


class EigenMetricsAccumulator:
    """Eigen metrics over many images: computed per image, then averaged over images (the protocol).

    Images without a valid ground-truth pixel are counted in ``n_skipped`` and left out of the mean.
    """

    def __init__(
        self, min_depth: float = 1e-3, max_depth: float | None = None, garg_crop: bool = False
    ) -> None:
        self.min_depth, self.max_depth, self.garg_crop = min_depth, max_depth, garg_crop
        self._sums = dict.fromkeys(METRIC_NAMES, 0.0)
        self.n_images = 0
        self.n_skipped = 0
        self.n_pixels = 0

    def add(self, pred_depth: ArrayOrTensor, gt_depth: ArrayOrTensor) -> dict[str, float]:
        """Add one image; returns its own metrics."""
        metrics = eigen_metrics(pred_depth, gt_depth, self.min_depth, self.max_depth, self.garg_crop)
        if metrics["n_pixels"] == 0:
            self.n_skipped += 1
            return metrics
        for name in METRIC_NAMES:
            self._sums[name] += metrics[name]
        self.n_images += 1
        self.n_pixels += metrics["n_pixels"]
        return metrics

    def result(self) -> dict[str, float]:
        """Mean of each metric over the images added (NaN when none had valid pixels), plus counts."""
        count = self.n_images
        means = {name: (total / count if count else float("nan")) for name, total in self._sums.items()}
        return {**means, "n_images": self.n_images, "n_skipped": self.n_skipped, "n_pixels": self.n_pixels}


def eigen_metrics_over_images(
    pairs: Iterable[tuple[ArrayOrTensor, ArrayOrTensor]],
    min_depth: float = 1e-3,
    max_depth: float | None = None,
    garg_crop: bool = False,
) -> dict[str, float]:
    """Image-averaged Eigen metrics over (prediction, ground truth) depth pairs."""
    accumulator = EigenMetricsAccumulator(min_depth, max_depth, garg_crop)
    for pred_depth, gt_depth in tqdm(pairs, desc="eigen metrics", unit="image", disable=None):
        accumulator.add(pred_depth, gt_depth)
    return accumulator.result()
