"""Label filters (paper §3.3, and a classical proxy beside them): which pixels become pseudo-labels.

Each keeps a pixel when a confidence test passes; ``threshold`` is the filter's one knob:

* ``pixel``: σ < t (paper best t = 0.9), σ the prediction's read-out in full-resolution pixels
  (:mod:`ucfnet.models.stereo.uncertainty`): with ``final_stage`` √U of the last cascade stage (the
  1/2 resolution stage), so t = 0.9 means a spread of 0.9 px at input resolution; with ``cascade``
  the three stages' spreads summed;
* ``area``: U_area < t (paper best t = 0.2);
* ``sgbm``: OpenCV SGBM's own disparity where its left-right check agrees within t px (the proxy
  labels of Tonioni et al. 2017 / Poggi et al. 2021, not the paper's method);
* ``sgbm_area``: the network's disparity where SGBM passes its left-right check within 1 px *and*
  the network agrees with SGBM within 1 px, together with every pixel where U_area < t;
* ``teacher``: a teacher's precomputed disparity (:mod:`ucfnet.pseudo_labels.teacher_maps`) where it
  passes each test its round switches on: its own left-right check within ``lrc_px``, the network's
  agreement within ``agreement_px``, and the network's U_area < t (``area``). Its uncertainty map,
  for the label metadata, is the disagreement ``|teacher − network|`` in px.

With ``rounds.rK.density`` the ``pixel`` and ``area`` filters get their threshold from the round's
predictions instead (:func:`density_threshold`): the one that labels that share of the pooled pixels.

The ``sgbm*`` filters need the pair's SGBM result (:func:`ucfnet.data.classical_stereo.pair_sgbm`),
``teacher`` the pair's :class:`~ucfnet.pseudo_labels.teacher_maps.TeacherView`.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

from ucfnet.config import FILTERS, SgbmParams
from ucfnet.data.classical_stereo import DEFAULT_LRC_THRESHOLD, LRCResult, pair_sgbm
from ucfnet.data.pairs import StereoPair
from ucfnet.errors import ConfigError
from ucfnet.inference.store import Prediction
from ucfnet.metrics import disparity_metrics, valid_ground_truth
from ucfnet.pseudo_labels.teacher_maps import TeacherView

METHODS = FILTERS
#: at most this many pixels are pooled for a density's threshold: a regular subsample beyond (64 MB)
DENSITY_SAMPLES = 1 << 24
#: the network and SGBM agree when their disparities differ by at most this many pixels
AGREEMENT_PX = 1.0


def needs_sgbm(method: str) -> bool:
    """Whether a filter uses the pair's SGBM result."""
    return method in ("sgbm", "sgbm_area")


def sgbm_for(pair: StereoPair, method: str, settings: SgbmParams | None) -> LRCResult | None:
    """The pair's SGBM result when ``method`` needs one (read and matched now), else None."""
    if not needs_sgbm(method):
        return None
    settings = settings or SgbmParams()
    return pair_sgbm(pair, settings.num_disparities, settings.block_size)


def check_filter(method: str, threshold: float) -> None:
    """One ConfigError for an unknown method or a threshold that is not a positive number."""
    if method not in METHODS:
        raise ConfigError(f"filter method {method!r} is unknown (expected one of {', '.join(METHODS)})")
    if not np.isfinite(threshold) or threshold <= 0:
        raise ConfigError(f"filter threshold {threshold!r} for method {method!r} must be a positive number")


def _area_map(prediction: Prediction, method: str) -> np.ndarray:
    if prediction.area is None:
        raise ConfigError(
            f"filter method {method!r} needs an area-level uncertainty map, but the prediction has none"
            " (the checkpoint that made it has no area net); use method 'pixel' or 'sgbm', or train area_net"
        )
    return prediction.area


def _need_sgbm(method: str, sgbm: LRCResult | None) -> LRCResult:
    if sgbm is None:
        raise ConfigError(f"filter method {method!r} needs the pair's SGBM result; none was given")
    return sgbm


def _need_teacher(teacher: TeacherView | None) -> TeacherView:
    if teacher is None:
        raise ConfigError("filter method 'teacher' needs the pair's teacher maps; none were given")
    return teacher


def teacher_disagreement(prediction: Prediction, teacher: TeacherView) -> np.ndarray:
    """``|teacher − network|`` in px; ``inf`` where the teacher has no disparity."""
    has_label = valid_ground_truth(teacher.disparity)
    gap = np.abs(teacher.disparity - np.asarray(prediction.disparity, dtype=np.float32))
    return np.where(has_label, gap, np.inf).astype(np.float32)


def teacher_mask(prediction: Prediction, teacher: TeacherView, threshold: float) -> np.ndarray:
    """``teacher``: the teacher's valid pixels that pass every test its round switches on."""
    keep = valid_ground_truth(teacher.disparity)
    tests = teacher.tests
    if tests.lrc_px is not None:
        if teacher.discrepancy is None:
            raise ConfigError("teacher.lrc_px needs the teacher's right-view maps; the pair's view has none")
        keep &= teacher.discrepancy <= tests.lrc_px
    if tests.agreement_px is not None:
        keep &= teacher_disagreement(prediction, teacher) <= tests.agreement_px
    if tests.area:
        keep &= keep_below(prediction.disparity, _area_map(prediction, "teacher"), threshold)
    return keep


def filter_uncertainty(prediction: Prediction, method: str, sgbm: LRCResult | None = None,
                       teacher: TeacherView | None = None) -> np.ndarray:
    """The map a filter thresholds: σ, the area probability, SGBM's LRC discrepancy (px), or the
    teacher's disagreement with the network (px)."""
    if method == "teacher":
        return teacher_disagreement(prediction, _need_teacher(teacher))
    if method == "pixel":
        return prediction.sigma
    if method in ("area", "sgbm_area"):
        return _area_map(prediction, method)
    if method == "sgbm":
        return _need_sgbm(method, sgbm).discrepancy
    raise ConfigError(f"filter method {method!r} is unknown (expected one of {', '.join(METHODS)})")


def keep_below(disparity: np.ndarray, uncertainty: np.ndarray, threshold: float) -> np.ndarray:
    """Pixels with a valid disparity (finite, > 0) whose uncertainty is below ``threshold``."""
    disparity = np.asarray(disparity)
    uncertainty = np.asarray(uncertainty)
    with np.errstate(invalid="ignore"):
        return valid_ground_truth(disparity) & np.isfinite(uncertainty) & (uncertainty < threshold)


def density_threshold(maps: Iterable[tuple[np.ndarray, np.ndarray]], density: float, stride: int = 1) -> float:
    """The threshold at which :func:`keep_below` keeps ``density`` of the pooled pixels of ``maps``
    ((disparity, uncertainty) per image, every ``stride``-th pixel of each pooled): the next float32
    above the uncertainty of rank ``round(density · n)``, so ties can only add labels. One ConfigError
    when fewer pixels than that have a valid disparity and a finite uncertainty."""
    values, n_pixels = [], 0
    for disparity, uncertainty in maps:
        disparity = np.asarray(disparity).ravel()[::stride]
        uncertainty = np.asarray(uncertainty, dtype=np.float32).ravel()[::stride]
        n_pixels += disparity.size
        values.append(uncertainty[valid_ground_truth(disparity) & np.isfinite(uncertainty)])
    pooled = np.concatenate(values) if values else np.empty(0, np.float32)
    rank = round(density * n_pixels)
    if not 1 <= rank <= pooled.size:
        raise ConfigError(f"label density {density} needs {rank} of {n_pixels} pixels, but only {pooled.size}"
                          " have a valid prediction and uncertainty")
    return float(np.nextafter(np.partition(pooled, rank - 1)[rank - 1], np.float32(np.inf)))


def sgbm_lrc_mask(sgbm_disparity: np.ndarray, discrepancy: np.ndarray, threshold: float) -> np.ndarray:
    """SGBM pixels (not holes) whose left-right discrepancy is at most ``threshold`` px."""
    with np.errstate(invalid="ignore"):
        return valid_ground_truth(np.asarray(sgbm_disparity)) & (np.asarray(discrepancy) <= threshold)


def sgbm_area_mask(disparity: np.ndarray, area: np.ndarray, sgbm_disparity: np.ndarray, discrepancy: np.ndarray,
                   threshold: float) -> np.ndarray:
    """``sgbm_area``: (SGBM passes LRC within 1 px and the network agrees within 1 px) or U_area < t."""
    disparity = np.asarray(disparity, dtype=np.float32)
    agrees = sgbm_lrc_mask(sgbm_disparity, discrepancy, DEFAULT_LRC_THRESHOLD) & valid_ground_truth(disparity)
    with np.errstate(invalid="ignore"):
        agrees &= np.abs(disparity - np.asarray(sgbm_disparity, dtype=np.float32)) <= AGREEMENT_PX
    return agrees | keep_below(disparity, area, threshold)


def filter_mask(prediction: Prediction, method: str, threshold: float, sgbm: LRCResult | None = None,
                teacher: TeacherView | None = None) -> np.ndarray:
    """Boolean H×W mask of the pixels the filter keeps as pseudo-labels."""
    check_filter(method, threshold)
    if method == "teacher":
        return teacher_mask(prediction, _need_teacher(teacher), threshold)
    if method == "sgbm":
        proxy = _need_sgbm(method, sgbm)
        return sgbm_lrc_mask(proxy.disparity, proxy.discrepancy, threshold)
    if method == "sgbm_area":
        proxy = _need_sgbm(method, sgbm)
        return sgbm_area_mask(prediction.disparity, _area_map(prediction, method), proxy.disparity,
                              proxy.discrepancy, threshold)
    return keep_below(prediction.disparity, filter_uncertainty(prediction, method), threshold)


def label_from_prediction(prediction: Prediction, method: str, threshold: float,
                          sgbm: LRCResult | None = None, teacher: TeacherView | None = None) -> np.ndarray:
    """The sparse pseudo-label: float32 H×W, 0 = no label; SGBM's disparity for ``sgbm``, the teacher's for
    ``teacher``, else the network's."""
    mask = filter_mask(prediction, method, threshold, sgbm, teacher)
    if method == "sgbm":
        source = _need_sgbm(method, sgbm).disparity
    elif method == "teacher":
        source = _need_teacher(teacher).disparity
    else:
        source = prediction.disparity
    return np.where(mask, source, 0).astype(np.float32)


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
