"""The round ledger: every round's pseudo-label metadata and metrics in one Parquet table.

Also the per-round target metrics of a prediction store (what ``predict@rK`` reports for the
model that entered round K), pooled per dataset.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pandas as pd
import pyarrow as pa

from ucfnet.data.formats import read_disparity
from ucfnet.data.pairs import StereoPair
from ucfnet.errors import InputFileError
from ucfnet.inference.store import read_prediction, read_prediction_table
from ucfnet.io.tables import write_table
from ucfnet.metrics import ErrorCounts, error_counts
from ucfnet.pseudo_labels.store import read_label_table

PathLike = str | os.PathLike[str]

#: one row per (round, dataset): the label statistics and the metrics of the model entering the round
LEDGER_SCHEMA = pa.schema([
    pa.field("round", pa.string(), nullable=False),
    pa.field("round_index", pa.int32(), nullable=False),
    pa.field("dataset", pa.string(), nullable=False),
    pa.field("n_pairs", pa.int32(), nullable=False),
    pa.field("n_usable_labels", pa.int32(), nullable=False),
    pa.field("filter", pa.string(), nullable=False),
    pa.field("threshold", pa.float64(), nullable=False),
    pa.field("label_density", pa.float64(), nullable=False),
    pa.field("label_d1_all", pa.float64(), nullable=True),
    pa.field("label_epe", pa.float64(), nullable=True),
    pa.field("overlap", pa.float64(), nullable=True),
    pa.field("input_epe", pa.float64(), nullable=True),
    pa.field("input_d1_all", pa.float64(), nullable=True),
    pa.field("input_bad2", pa.float64(), nullable=True),
    pa.field("model_checksum", pa.string(), nullable=False),
    pa.field("params_hash", pa.string(), nullable=False),
])


#: the key of predict.json that lists every adaptation target's pairs and scale, beside the
#: labelled datasets' metrics (no dataset is named so)
TARGETS_KEY = "targets"


def target_scales(pairs_by_spec: Mapping[str, Sequence[StereoPair]]) -> dict[str, dict[str, Any]]:
    """Per adaptation target spec: its pair count and the scale its pairs are seen at (a
    ``?scale=auto`` resolved; None for a target with no pair yet), as ``predict@rK`` records them."""
    return {spec: {"n_pairs": len(pairs), "scale": pairs[0].scale if pairs else None}
            for spec, pairs in pairs_by_spec.items()}


def prediction_metrics(
    predictions_dir: PathLike, pairs: Sequence[StereoPair], max_disp: float | None = None
) -> dict[str, dict[str, float]]:
    """Pooled EPE / D1 / bad-k of a prediction store against ground truth, per dataset name.

    With ``max_disp`` (evaluate's ``exclude_beyond_max_disp``), ground truth at or beyond it is not scored.
    Pairs without ground truth are skipped; a dataset with none is absent from the result.
    """
    predictions_dir = Path(predictions_dir)
    table = read_prediction_table(predictions_dir)
    npz_of = dict(zip(table["pair_id"], table["npz"]))
    pooled: dict[str, ErrorCounts] = {}
    n_pairs: dict[str, int] = {}
    for pair in pairs:
        if pair.disparity is None:
            continue
        if pair.pair_id not in npz_of:
            raise InputFileError(f"{predictions_dir}: no prediction for pair {pair.pair_id} ({pair.left})")
        prediction = read_prediction(predictions_dir / npz_of[pair.pair_id])
        counts = error_counts(prediction.disparity, read_disparity(pair.disparity), max_disp)
        pooled[pair.dataset] = pooled.get(pair.dataset, ErrorCounts()).add(counts)
        n_pairs[pair.dataset] = n_pairs.get(pair.dataset, 0) + 1
    return {name: {**counts.as_metrics(), "n_pairs": n_pairs[name]} for name, counts in pooled.items()}


@dataclass(frozen=True)
class RoundOutputs:
    """Where one round's outputs live."""

    name: str
    labels_dir: Path
    predict_metrics: Path


def _mean_or_nan(values: pd.Series) -> float:
    values = values.dropna()
    return float(values.mean()) if len(values) else float("nan")


def _dataset_of(pairs: Sequence[StereoPair]) -> dict[str, str]:
    return {pair.pair_id: pair.dataset for pair in pairs}


def build_ledger(rounds: Sequence[RoundOutputs], pairs: Sequence[StereoPair]) -> pd.DataFrame:
    """One row per (round, dataset): label density / D1 / EPE / overlap and the input model's metrics."""
    dataset_of = _dataset_of(pairs)
    rows = []
    for index, outputs in enumerate(rounds, start=1):
        labels = read_label_table(outputs.labels_dir)
        labels = labels.assign(dataset=labels["pair_id"].map(dataset_of).fillna("unknown"))
        metrics = json.loads(outputs.predict_metrics.read_text()) if outputs.predict_metrics.is_file() else {}
        for dataset, group in labels.groupby("dataset", sort=True):
            input_metrics = metrics.get(dataset) or {}
            rows.append({
                "round": outputs.name, "round_index": index, "dataset": dataset,
                "n_pairs": len(group), "n_usable_labels": int(group["usable"].sum()),
                "filter": str(group["filter"].iloc[0]), "threshold": float(group["threshold"].iloc[0]),
                "label_density": float(group["density"].mean()),
                "label_d1_all": _mean_or_nan(group["label_d1_all"]),
                "label_epe": _mean_or_nan(group["label_epe"]),
                "overlap": _mean_or_nan(group["overlap"]),
                "input_epe": _nan_if_none(input_metrics.get("epe")),
                "input_d1_all": _nan_if_none(input_metrics.get("d1_all")),
                "input_bad2": _nan_if_none(input_metrics.get("bad2")),
                "model_checksum": str(group["model_checksum"].iloc[0]),
                "params_hash": str(group["params_hash"].iloc[0]),
            })
    return pa.Table.from_pylist(rows, schema=LEDGER_SCHEMA).to_pandas()


def _nan_if_none(value: float | None) -> float:
    return float("nan") if value is None else float(value)


def write_ledger(ledger: pd.DataFrame, path: PathLike) -> Path:
    """Write the ledger Parquet with its explicit schema, atomically."""
    return write_table(pa.Table.from_pandas(ledger, schema=LEDGER_SCHEMA, preserve_index=False), path)


def ledger_summary(ledger: pd.DataFrame) -> dict[str, dict[str, dict[str, float]]]:
    """Nested {round: {dataset: {label_density, label_d1_all, input_d1_all, …}}} for metrics JSON."""
    keys = ("label_density", "label_d1_all", "label_epe", "overlap", "input_epe", "input_d1_all", "input_bad2")
    summary: dict[str, dict[str, dict[str, float]]] = {}
    for row in ledger.itertuples(index=False):
        summary.setdefault(row.round, {})[row.dataset] = {key: getattr(row, key) for key in keys}
    return summary
