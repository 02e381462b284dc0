"""Uncertainty filters (paper §3.3) and the pseudo-label store of one adaptation round.

Filters keep a predicted pixel when its uncertainty is below a threshold:

* ``pixel``: σ = √U_pixel < t (paper best t = 0.9),
* ``area``:  U_area < t (paper best t = 0.2).

The store of a round is a folder, replaced as a whole::

    <out_dir>/<pair_id>.png     KITTI uint16 PNG: disparity × 256, 0 = no label
    <out_dir>/labels.parquet    one row an image (LABEL_SCHEMA)
"""

from __future__ import annotations

import logging
import math
import os
from collections.abc import Callable, Sequence
from datetime import datetime, timezone
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
from tqdm import tqdm

from ucfnet.config import DENSITY_FILTERS, SgbmParams, TeacherParams
from ucfnet.data.formats import KITTI_SCALE, read_disparity, write_kitti_disparity
from ucfnet.data.pairs import StereoPair
from ucfnet.errors import ConfigError, InputFileError
from ucfnet.inference.store import file_stem, read_prediction, read_prediction_table
from ucfnet.io.atomic import atomic_directory
from ucfnet.io.tables import read_table, write_rows
from ucfnet.pseudo_labels.filters import (
    DENSITY_SAMPLES,
    check_filter,
    density_threshold,
    filter_uncertainty,
    label_from_prediction,
    label_quality,
    sgbm_for,
)
from ucfnet.pseudo_labels.teacher_maps import TeacherFolder, TeacherView

log = logging.getLogger(__name__)

PathLike = str | os.PathLike[str]

LABELS_TABLE = "labels.parquet"

#: the largest disparity a KITTI uint16 PNG can hold
KITTI_MAX_DISPARITY = np.iinfo(np.uint16).max / KITTI_SCALE

LABEL_SCHEMA = pa.schema([
    pa.field("pair_id", pa.string(), nullable=False),
    pa.field("round", pa.string(), nullable=False),
    pa.field("filter", pa.string(), nullable=False),
    pa.field("threshold", pa.float64(), nullable=False),
    pa.field("height", pa.int32(), nullable=False),
    pa.field("width", pa.int32(), nullable=False),
    pa.field("n_labelled", pa.int64(), nullable=False),
    pa.field("n_clipped", pa.int64(), nullable=False),  # labels ≥ KITTI_MAX_DISPARITY, clipped
    pa.field("density", pa.float64(), nullable=False),  # share of all pixels labelled, in [0, 1]
    pa.field("usable", pa.bool_(), nullable=False),  # density > 0
    # statistics of the filter's own uncertainty map (σ in px, or area probability)
    pa.field("uncertainty_kept_mean", pa.float64(), nullable=False),  # NaN when nothing kept
    pa.field("uncertainty_kept_median", pa.float64(), nullable=False),
    pa.field("uncertainty_all_mean", pa.float64(), nullable=False),
    pa.field("uncertainty_all_median", pa.float64(), nullable=False),
    pa.field("has_gt", pa.bool_(), nullable=False),
    # against ground truth, NaN without it: EPE (px), D1 (percent) on labelled pixels, and the share
    # of valid ground-truth pixels that carry a label, in [0, 1]
    pa.field("label_epe", pa.float64(), nullable=False),
    pa.field("label_d1_all", pa.float64(), nullable=False),
    pa.field("overlap", pa.float64(), nullable=False),
    pa.field("label_path", pa.string(), nullable=False),  # relative to the store folder
    pa.field("model_checksum", pa.string(), nullable=False),
    pa.field("params_hash", pa.string(), nullable=False),
    pa.field("created", pa.timestamp("us", tz="UTC"), nullable=False),
])


def _as_stored(label: np.ndarray) -> tuple[np.ndarray, int]:
    """The label as the KITTI PNG will hold it (same quantisation as ``write_kitti_disparity``), so
    figures describe what is stored, and how many pixels had to be clipped."""
    scaled = np.round(label.astype(np.float64) * KITTI_SCALE)
    top = np.iinfo(np.uint16).max
    n_clipped = int((scaled > top).sum())
    stored = np.where(label > 0, np.clip(scaled, 1, top), 0) / KITTI_SCALE
    return stored.astype(np.float32), n_clipped


def _mean_median(values: np.ndarray) -> tuple[float, float]:
    values = values[np.isfinite(values)]
    if values.size == 0:
        return float("nan"), float("nan")
    return float(values.mean()), float(np.median(values))


def _teacher_views(pairs: Sequence[StereoPair], method: str,
                   teacher: TeacherParams | None) -> Callable[[StereoPair], TeacherView] | None:
    """For ``method='teacher'``: a reader of each pair's teacher view, every pair's map found first."""
    if method != "teacher":
        return None
    tests = teacher or TeacherParams()
    folder = TeacherFolder.open(tests.maps)
    keys = folder.keys(pairs)
    return lambda pair: folder.view(pair, keys[pair.pair_id], tests)


def write_round_labels(
    predictions_dir: PathLike,
    pairs: Sequence[StereoPair],
    out_dir: PathLike,
    *,
    method: str,
    threshold: float,
    round_name: str,
    model_checksum: str,
    params_hash: str,
    sgbm: SgbmParams | None = None,
    teacher: TeacherParams | None = None,
    density: float | None = None,
) -> pd.DataFrame:
    """Filter every pair's prediction into a KITTI PNG pseudo-label and write the round's store.

    ``out_dir`` is replaced as a whole (atomically). Labels ≥ :data:`KITTI_MAX_DISPARITY` cannot be
    stored; they are clipped and counted in ``n_clipped``. An image with no kept pixel is recorded
    with density 0 and ``usable=False``. ``teacher`` (its maps and tests) is read with ``method='teacher'``:
    every pair's map is found before any label is made. With ``density`` (``pixel`` or ``area``) the
    threshold is the one that labels that share of the pairs' pixels, pooled (:func:`density_threshold`),
    and each row records it.
    """
    check_filter(method, threshold)
    teacher_of = _teacher_views(pairs, method, teacher)
    predictions_dir = Path(predictions_dir)
    table = read_prediction_table(predictions_dir)
    npz_of = dict(zip(table["pair_id"], table["npz"]))
    missing = [pair.pair_id for pair in pairs if pair.pair_id not in npz_of]
    if missing:
        raise InputFileError(
            f"{predictions_dir}: no prediction for pair(s) {', '.join(missing[:5])}"
            f"{' …' if len(missing) > 5 else ''} (run predict on the same pairs first)"
        )
    if density is not None:
        threshold = _threshold_at_density(predictions_dir, table, pairs, method, density)
        log.info("%s: %s threshold %.6g labels %.4f of the pixels", round_name, method, threshold, density)
    rows = []
    with atomic_directory(out_dir) as tmp:
        for pair in tqdm(pairs, desc=f"labels {round_name}", unit="pair", disable=None):
            npz_path = predictions_dir / npz_of[pair.pair_id]
            prediction = read_prediction(npz_path)
            proxy = sgbm_for(pair, method, sgbm)
            view = teacher_of(pair) if teacher_of else None
            uncertainty = filter_uncertainty(prediction, method, proxy, view)
            label = label_from_prediction(prediction, method, threshold, proxy, view)
            label, n_clipped = _as_stored(label)
            name = f"{file_stem(pair.pair_id)}.png"
            write_kitti_disparity(tmp / name, label)
            ground_truth = None
            if pair.disparity is not None:
                ground_truth = read_disparity(pair.disparity)
                if ground_truth.shape != label.shape:
                    raise InputFileError(
                        f"{pair.disparity}: ground truth is {ground_truth.shape[0]}x{ground_truth.shape[1]}"
                        f" but the prediction {npz_path} is {label.shape[0]}x{label.shape[1]}"
                    )
            quality = label_quality(label, ground_truth)
            kept = label > 0
            kept_mean, kept_median = _mean_median(uncertainty[kept])
            all_mean, all_median = _mean_median(uncertainty.ravel())
            rows.append({
                "pair_id": pair.pair_id, "round": round_name, "filter": method, "threshold": float(threshold),
                "height": label.shape[0], "width": label.shape[1],
                "n_labelled": quality["n_labelled"], "n_clipped": n_clipped,
                "density": quality["density"], "usable": quality["n_labelled"] > 0,
                "uncertainty_kept_mean": kept_mean, "uncertainty_kept_median": kept_median,
                "uncertainty_all_mean": all_mean, "uncertainty_all_median": all_median,
                "has_gt": ground_truth is not None, "label_epe": quality["label_epe"],
                "label_d1_all": quality["label_d1_all"], "overlap": quality["overlap"],
                "label_path": name, "model_checksum": model_checksum, "params_hash": params_hash,
                "created": datetime.now(timezone.utc),
            })
        result = write_rows(rows, LABEL_SCHEMA, tmp / LABELS_TABLE)
    return result.to_pandas()


def _threshold_at_density(predictions_dir: Path, table: pd.DataFrame, pairs: Sequence[StereoPair], method: str,
                          density: float) -> float:
    """``method``'s threshold that labels ``density`` of the pairs' predicted pixels, pooled."""
    if method not in DENSITY_FILTERS:
        raise ConfigError(f"a label density chooses the threshold of {' or '.join(DENSITY_FILTERS)}, not of {method!r}")
    rows = table.set_index("pair_id").loc[[pair.pair_id for pair in pairs]]
    stride = max(1, math.ceil(int((rows["height"] * rows["width"]).sum()) / DENSITY_SAMPLES))
    predictions = (read_prediction(predictions_dir / npz) for npz in rows["npz"])
    return density_threshold(((p.disparity, filter_uncertainty(p, method)) for p in predictions), density, stride)


def read_label_table(path: PathLike) -> pd.DataFrame:
    """Read ``labels.parquet`` (or the store folder holding it), validating its schema."""
    path = Path(path)
    if path.is_dir():
        path = path / LABELS_TABLE
    return read_table(path, LABEL_SCHEMA, "pseudo-label").to_pandas()


def usable_label_paths(labels_parquet: PathLike) -> dict[str, Path]:
    """pair_id → label PNG path for every image whose label is not empty (density > 0)."""
    labels_parquet = Path(labels_parquet)
    table = read_label_table(labels_parquet)
    base = labels_parquet if labels_parquet.is_dir() else labels_parquet.parent
    usable = table[table["density"] > 0]
    return {pair_id: base / name for pair_id, name in zip(usable["pair_id"], usable["label_path"])}
