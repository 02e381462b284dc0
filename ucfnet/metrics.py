"""Disparity metrics of the paper's tables: EPE, D1 (KITTI rule), bad-1/2/3, in percent.

All functions take NumPy arrays or tensors of the same H×W shape; ground truth follows the
project convention (invalid = 0, NaN or inf). Per-dataset figures are pooled over pixels
(sums of errors and counts), which is how the KITTI devkit's ``D1_all`` over a set is defined.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

BAD_THRESHOLDS = (1.0, 2.0, 3.0)
D1_ABSOLUTE = 3.0
D1_RELATIVE = 0.05


def _as_numpy(array: np.ndarray | torch.Tensor) -> np.ndarray:
    if isinstance(array, torch.Tensor):
        return array.detach().float().cpu().numpy()
    return np.asarray(array, dtype=np.float32)


def valid_ground_truth(gt: np.ndarray, max_disp: float | None = None) -> np.ndarray:
    """Mask of usable ground-truth pixels: finite, > 0 and (optionally) < ``max_disp``."""
    mask = np.isfinite(gt) & (gt > 0)
    if max_disp is not None:
        mask &= gt < max_disp
    return mask


@dataclass
class ErrorCounts:
    """Sufficient statistics to pool metrics over many images."""

    n_pixels: int = 0
    abs_error_sum: float = 0.0
    d1_count: int = 0
    bad_counts: tuple[int, ...] = (0, 0, 0)

    def add(self, other: ErrorCounts) -> ErrorCounts:
        return ErrorCounts(
            self.n_pixels + other.n_pixels,
            self.abs_error_sum + other.abs_error_sum,
            self.d1_count + other.d1_count,
            tuple(a + b for a, b in zip(self.bad_counts, other.bad_counts)),
        )

    def as_metrics(self) -> dict[str, float]:
        """EPE in pixels, the rest in percent; NaN when no pixel was valid."""
        if self.n_pixels == 0:
            nan = float("nan")
            return {"epe": nan, "d1_all": nan, "bad1": nan, "bad2": nan, "bad3": nan, "n_pixels": 0}
        scale = 100.0 / self.n_pixels
        metrics = {"epe": self.abs_error_sum / self.n_pixels, "d1_all": self.d1_count * scale}
        for threshold, count in zip(BAD_THRESHOLDS, self.bad_counts):
            metrics[f"bad{int(threshold)}"] = count * scale
        metrics["n_pixels"] = self.n_pixels
        return metrics


def error_counts(
    pred: np.ndarray | torch.Tensor,
    gt: np.ndarray | torch.Tensor,
    max_disp: float | None = None,
    mask: np.ndarray | None = None,
) -> ErrorCounts:
    """Error statistics of ``pred`` over valid ``gt`` pixels (further restricted by ``mask``)."""
    pred_np, gt_np = _as_numpy(pred), _as_numpy(gt)
    if pred_np.shape != gt_np.shape:
        raise ValueError(f"prediction shape {pred_np.shape} differs from ground truth shape {gt_np.shape}")
    valid = valid_ground_truth(gt_np, max_disp)
    if mask is not None:
        valid &= np.asarray(mask, dtype=bool)
    error = np.abs(np.nan_to_num(pred_np[valid], nan=0.0, posinf=0.0, neginf=0.0) - gt_np[valid])
    d1 = (error > D1_ABSOLUTE) & (error > D1_RELATIVE * gt_np[valid])
    return ErrorCounts(
        n_pixels=int(valid.sum()),
        abs_error_sum=float(error.sum(dtype=np.float64)),
        d1_count=int(d1.sum()),
        bad_counts=tuple(int((error > t).sum()) for t in BAD_THRESHOLDS),
    )


def disparity_metrics(
    pred: np.ndarray | torch.Tensor,
    gt: np.ndarray | torch.Tensor,
    max_disp: float | None = None,
    mask: np.ndarray | None = None,
) -> dict[str, float]:
    """EPE, D1_all, bad-1/2/3 (percent) and the number of pixels they were computed over."""
    return error_counts(pred, gt, max_disp, mask).as_metrics()
