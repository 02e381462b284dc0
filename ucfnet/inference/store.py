"""The prediction store of one round: one ``<pair_id>.npz`` a pair and ``predictions.parquet``.

    <out_dir>/<pair_id>.npz        disparity float32, sigma float16, area float16 (with an area net)
    <out_dir>/predictions.parquet  one row a pair (PREDICTION_SCHEMA)

Written as a whole by :func:`ucfnet.inference.predictor.predict_pairs` through
:func:`ucfnet.io.atomic.atomic_directory`, so a killed run leaves the previous store intact.
Each row carries the checksum of the model that made it and the precision: a later run with the
same model and precision reuses the rows of the pairs it already has (:func:`reusable_rows`) and
predicts only the new ones; a changed model re-predicts everything.
"""

from __future__ import annotations

import logging
import os
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa

from ucfnet.errors import InputFileError, UCFNetError
from ucfnet.io.tables import read_table

PathLike = str | os.PathLike[str]

log = logging.getLogger(__name__)

PREDICTIONS_TABLE = "predictions.parquet"

PREDICTION_SCHEMA = pa.schema([
    pa.field("pair_id", pa.string(), nullable=False),
    pa.field("npz", pa.string(), nullable=False),  # relative to the store folder
    pa.field("height", pa.int32(), nullable=False),
    pa.field("width", pa.int32(), nullable=False),
    pa.field("sigma_mean", pa.float32(), nullable=False),
    pa.field("sigma_median", pa.float32(), nullable=False),
    pa.field("area_mean", pa.float32(), nullable=True),  # null without an area net
    pa.field("seconds", pa.float64(), nullable=False),
    # the key a later run reuses this row by, with the pair id (a content hash of its images)
    pa.field("model_sha256", pa.string(), nullable=False),
    pa.field("precision", pa.string(), nullable=False),
    pa.field("scale", pa.float64(), nullable=True),  # the pair's scale (null: 1); a row is reused only at it
])

# Pair ids become file names; content hashes always match this.
_SAFE_ID = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]*$")


@dataclass
class Prediction:
    """One pair's prediction at input resolution: disparity and σ in pixels, area probability in (0, 1)."""

    disparity: np.ndarray
    sigma: np.ndarray
    area: np.ndarray | None = None
    #: every σ read-out of the network by name (``sigma`` is the configured one); a live prediction's
    #: only: a store keeps ``sigma`` alone
    sigmas: dict[str, np.ndarray] = field(default_factory=dict)

    @property
    def shape(self) -> tuple[int, int]:
        return tuple(self.disparity.shape)


def file_stem(pair_id: str) -> str:
    """The file name stem of a pair's outputs; a pair id that is not a safe file name is an error."""
    if not _SAFE_ID.match(pair_id):
        raise InputFileError(
            f"pair id {pair_id!r} cannot name a file (expected letters, digits, '.', '_' or '-')"
        )
    return pair_id


def save_prediction(path: Path, prediction: Prediction) -> None:
    """Write one pair's ``<pair_id>.npz`` (σ and the area map as float16, as the store keeps them)."""
    arrays = {"disparity": prediction.disparity.astype(np.float32), "sigma": prediction.sigma.astype(np.float16)}
    if prediction.area is not None:
        arrays["area"] = prediction.area.astype(np.float16)
    np.savez_compressed(path, **arrays)


def read_prediction(path: PathLike) -> Prediction:
    """Read one ``<pair_id>.npz`` of a prediction store (arrays back as float32)."""
    path = Path(path)
    if not path.is_file():
        raise InputFileError(f"{path}: file not found (expected a ucfnet prediction .npz)")
    try:
        with np.load(path) as archive:
            arrays = {key: archive[key].astype(np.float32) for key in archive.files}
    except (OSError, ValueError) as error:
        raise InputFileError(f"{path}: unreadable ({error}); expected a ucfnet prediction .npz") from error
    missing = {"disparity", "sigma"} - arrays.keys()
    if missing:
        raise InputFileError(f"{path}: missing array(s) {sorted(missing)} (expected disparity and sigma)")
    shapes = {key: value.shape for key, value in arrays.items()}
    if len(set(shapes.values())) != 1 or arrays["disparity"].ndim != 2:
        raise InputFileError(f"{path}: arrays of shapes {shapes} (expected equal HxW maps)")
    return Prediction(disparity=arrays["disparity"], sigma=arrays["sigma"], area=arrays.get("area"))


def read_prediction_table(predictions_dir: PathLike) -> pd.DataFrame:
    """Read and validate ``predictions.parquet`` of a prediction store."""
    return read_table(Path(predictions_dir) / PREDICTIONS_TABLE, PREDICTION_SCHEMA, "prediction store").to_pandas()


def reusable_rows(store_dir: PathLike, model_sha256: str, precision: str) -> dict[str, dict]:
    """``{pair_id: row}`` of an existing store's predictions made by the same model at the same
    precision whose ``.npz`` is still there; empty when there is no readable store."""
    store_dir = Path(store_dir)
    if not (store_dir / PREDICTIONS_TABLE).is_file():
        return {}
    try:
        table = read_prediction_table(store_dir)
    except UCFNetError as error:
        log.warning("%s: earlier predictions not reused (%s)", store_dir, error)
        return {}
    rows = {}
    for row in table.to_dict("records"):
        if row["model_sha256"] == model_sha256 and row["precision"] == precision \
                and (store_dir / row["npz"]).is_file():
            rows[row["pair_id"]] = row
    return rows
