"""Sparsification ("ROC") curves of an uncertainty map and their area (paper §4, ROC figure).

Pixels with valid ground truth are sorted by decreasing uncertainty; 5 % of them are removed at a
time (fractions removed 0, 0.05, …, 0.95) and the error (D1 or bad-2, percent) of what remains is
the curve. Its AUC is the trapezoid integral over the fraction *kept* (0.05 … 1): lower is better.
The oracle curve ranks pixels by their true error and bounds every uncertainty from below.

Pooling over several images concatenates their pixels (:func:`pool_pixels`), so every pixel
weighs the same, as the KITTI devkit pools D1 over a set.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pandas as pd

from ucfnet.errors import ConfigError
from ucfnet.metrics import D1_ABSOLUTE, D1_RELATIVE, disparity_metrics, valid_ground_truth
from ucfnet.pseudo_labels.filters import keep_below, label_quality, sgbm_area_mask, sgbm_lrc_mask

METRICS = {"d1": "d1_all", "bad2": "bad2"}
BAD2_THRESHOLD = 2.0
DEFAULT_STEPS = 20

#: the thresholds of the paper's grid (pixel, area) and of the classical proxy filters beside them
PAPER_SWEEPS = {"pixel": (0.7, 0.8, 0.9, 1.0), "area": (0.1, 0.2, 0.3, 0.4, 0.5)}
#: the pixel filter's grid per σ read-out (ucfnet.models.stereo.uncertainty.PIXEL_UNCERTAINTIES): the
#: paper's for the 1/2 stage's σ; the cascade sum is about three times larger (its median 5–6 px on the
#: default's pre-trained model against 1.4–2.0), so its grid spans the same 2–60 % label densities
PIXEL_SWEEPS = {"final_stage": PAPER_SWEEPS["pixel"], "cascade": (2.0, 3.0, 4.0, 5.0, 6.0)}
PROXY_SWEEPS = {"sgbm": (0.5, 1.0, 2.0), "sgbm_area": (0.1, 0.2, 0.3, 0.4, 0.5)}


@dataclass
class SparsificationCurve:
    """Error (percent) of the pixels left after removing ``fractions`` of them; AUC over the fraction kept."""

    fractions: np.ndarray
    values: np.ndarray
    auc: float
    metric: str

    def to_frame(self) -> pd.DataFrame:
        return pd.DataFrame({"fraction_removed": self.fractions, "fraction_kept": 1.0 - self.fractions,
                             self.metric: self.values})


def pool_pixels(
    predictions: Sequence[np.ndarray], ground_truths: Sequence[np.ndarray], uncertainties: Sequence[np.ndarray]
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Concatenate the pixels of several images into three flat arrays (pred, gt, uncertainty)."""
    if not (len(predictions) == len(ground_truths) == len(uncertainties)):
        raise ValueError("pool_pixels needs as many ground truths and uncertainty maps as predictions")
    flat = [[np.asarray(a, dtype=np.float32).ravel() for a in arrays]
            for arrays in (predictions, ground_truths, uncertainties)]
    for p, g, u in zip(*flat):
        if not (p.size == g.size == u.size):
            raise ValueError(f"image maps differ in size: {p.size}, {g.size}, {u.size} pixels")
    return tuple(np.concatenate(arrays) if arrays else np.zeros(0, np.float32) for arrays in flat)


def _prepare(pred: np.ndarray, gt: np.ndarray, uncertainty: np.ndarray, metric: str):
    if metric not in METRICS:
        raise ConfigError(f"sparsification metric {metric!r} is unknown (expected one of {', '.join(METRICS)})")
    pred, gt, uncertainty = (np.asarray(a, dtype=np.float32).ravel() for a in (pred, gt, uncertainty))
    if not (pred.size == gt.size == uncertainty.size):
        raise ValueError(f"pred, gt and uncertainty differ in size: {pred.size}, {gt.size}, {uncertainty.size}")
    valid = valid_ground_truth(gt)
    return pred[valid], gt[valid], uncertainty[valid]


def _curve_from_order(
    pred: np.ndarray, gt: np.ndarray, order: np.ndarray, metric: str, steps: int
) -> SparsificationCurve:
    fractions = np.arange(steps) / steps
    values = np.full(steps, np.nan)
    n = pred.size
    for i, fraction in enumerate(fractions):
        kept = order[round(fraction * n):]
        values[i] = disparity_metrics(pred[kept], gt[kept])[METRICS[metric]]
    kept_fraction = (1.0 - fractions)[::-1]
    auc = float(np.trapezoid(values[::-1], kept_fraction)) if n else float("nan")
    return SparsificationCurve(fractions=fractions, values=values, auc=auc, metric=metric)


def _descending(key: np.ndarray) -> np.ndarray:
    # NaN uncertainty counts as the most uncertain; a stable sort keeps runs reproducible.
    key = np.where(np.isnan(key), np.inf, key)
    return np.argsort(-key, kind="stable")


def sparsification_curve(
    pred: np.ndarray, gt: np.ndarray, uncertainty: np.ndarray, metric: str = "d1", steps: int = DEFAULT_STEPS
) -> SparsificationCurve:
    """The curve of ``uncertainty`` (any shape; flattened; only valid-GT pixels count)."""
    pred, gt, uncertainty = _prepare(pred, gt, uncertainty, metric)
    return _curve_from_order(pred, gt, _descending(uncertainty), metric, steps)


def oracle_error(pred: np.ndarray, gt: np.ndarray, metric: str) -> np.ndarray:
    """Per-pixel error over the metric's outlier threshold (> 1 = outlier): the ideal uncertainty."""
    error = np.abs(np.nan_to_num(pred, nan=np.inf) - gt)
    if metric == "d1":
        return error / np.maximum(D1_ABSOLUTE, D1_RELATIVE * gt)
    return error / BAD2_THRESHOLD


def oracle_curve(
    pred: np.ndarray, gt: np.ndarray, uncertainty: np.ndarray | None = None, metric: str = "d1",
    steps: int = DEFAULT_STEPS,
) -> SparsificationCurve:
    """The curve of the ideal ranking (by true error); ``uncertainty`` is ignored but accepted so
    the call matches :func:`sparsification_curve`."""
    placeholder = np.zeros_like(np.asarray(gt, dtype=np.float32)) if uncertainty is None else uncertainty
    pred, gt, _ = _prepare(pred, gt, placeholder, metric)
    return _curve_from_order(pred, gt, _descending(oracle_error(pred, gt, metric)), metric, steps)


def threshold_sweep(
    pred: np.ndarray, gt: np.ndarray, uncertainty: np.ndarray, thresholds: Sequence[float]
) -> pd.DataFrame:
    """One row a threshold (keep ``uncertainty < t``): density in [0, 1] over all pixels, label D1
    (percent) and EPE on kept pixels, and overlap (share of valid GT pixels kept), as in the
    paper's threshold-ablation table. Pool several images with :func:`pool_pixels` first."""
    pred, gt, uncertainty = (np.asarray(a, dtype=np.float32) for a in (pred, gt, uncertainty))
    rows = []
    for threshold in thresholds:
        label = np.where(keep_below(pred, uncertainty, threshold), pred, 0)
        quality = label_quality(label, gt)
        rows.append({"threshold": float(threshold), "density": quality["density"],
                     "label_d1_all": quality["label_d1_all"], "label_epe": quality["label_epe"],
                     "overlap": quality["overlap"]})
    return pd.DataFrame(rows)


def proxy_sweep(method: str, pred: np.ndarray, gt: np.ndarray, sgbm_pred: np.ndarray, sgbm_discrepancy: np.ndarray,
                area: np.ndarray | None = None) -> pd.DataFrame:
    """:func:`threshold_sweep` for the ``sgbm`` and ``sgbm_area`` filters (:data:`PROXY_SWEEPS`), on
    pooled pixels: ``sgbm`` labels with SGBM's disparity, ``sgbm_area`` with the network's."""
    pred, gt, sgbm_pred, sgbm_discrepancy = (np.asarray(a, dtype=np.float32)
                                             for a in (pred, gt, sgbm_pred, sgbm_discrepancy))
    rows = []
    for threshold in PROXY_SWEEPS[method]:
        if method == "sgbm":
            label = np.where(sgbm_lrc_mask(sgbm_pred, sgbm_discrepancy, threshold), sgbm_pred, 0)
        else:
            if area is None:
                raise ConfigError("the sgbm_area sweep needs the area-level uncertainty of every pixel")
            label = np.where(sgbm_area_mask(pred, area, sgbm_pred, sgbm_discrepancy, threshold), pred, 0)
        quality = label_quality(label, gt)
        rows.append({"threshold": float(threshold), "density": quality["density"],
                     "label_d1_all": quality["label_d1_all"], "label_epe": quality["label_epe"],
                     "overlap": quality["overlap"]})
    return pd.DataFrame(rows)
