"""Parquet manifests (one table a dataset) and the rejected-files table for scanned input.

Paths are stored relative to the manifest's folder (POSIX separators) so a manifest stays valid
when the repository is moved or checked out elsewhere; reading resolves them back.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path

import pyarrow as pa

from ucfnet.data.pairs import StereoPair
from ucfnet.errors import InputFileError
from ucfnet.io.tables import read_table, write_table

MANIFEST_SCHEMA = pa.schema([
    pa.field("pair_id", pa.string(), nullable=False),
    pa.field("dataset", pa.string(), nullable=False),
    pa.field("domain", pa.string(), nullable=False),
    pa.field("split", pa.string(), nullable=False),
    pa.field("left", pa.string(), nullable=False),
    pa.field("right", pa.string(), nullable=False),
    pa.field("disparity", pa.string(), nullable=True),
    pa.field("calib", pa.string(), nullable=True),
    pa.field("height", pa.int32(), nullable=False),
    pa.field("width", pa.int32(), nullable=False),
    pa.field("has_gt", pa.bool_(), nullable=False),
    # the scale a ``SPEC?scale=auto`` of this dataset is seen at, chosen once by the target_manifests
    # stage (:func:`ucfnet.data.target_checks.auto_scale`); null when no spec asks for auto
    pa.field("auto_scale", pa.float64(), nullable=True),
])

REJECTED_SCHEMA = pa.schema([
    pa.field("path", pa.string(), nullable=False),
    pa.field("reason", pa.string(), nullable=False),
    pa.field("time", pa.timestamp("us", tz="UTC"), nullable=False),
])


@dataclass(frozen=True)
class RejectedFile:
    """A scanned input file that was skipped, and why."""

    path: Path
    reason: str
    time: datetime


def reject(path: Path, reason: str) -> RejectedFile:
    """A :class:`RejectedFile` stamped with the current UTC time."""
    return RejectedFile(path=Path(path), reason=reason, time=datetime.now(timezone.utc))


def _relative(path: Path | None, base: Path) -> str | None:
    if path is None:
        return None
    return Path(os.path.relpath(Path(path).resolve(), base.resolve())).as_posix()


def _absolute(text: str | None, base: Path) -> Path | None:
    if text is None:
        return None
    path = Path(text)
    return path if path.is_absolute() else Path(os.path.normpath(base / path))


def write_manifest(pairs: Sequence[StereoPair], path: str | os.PathLike[str],
                   auto_scale: float | None = None) -> Path:
    """Write ``pairs`` as a Parquet manifest at ``path`` (atomically), with the scale ``?scale=auto``
    resolved to for them (None: not asked); returns the path."""
    path = Path(path)
    base = path.parent
    columns = {
        "pair_id": [p.pair_id for p in pairs], "dataset": [p.dataset for p in pairs],
        "domain": [p.domain for p in pairs], "split": [p.split for p in pairs],
        "left": [_relative(p.left, base) for p in pairs],
        "right": [_relative(p.right, base) for p in pairs],
        "disparity": [_relative(p.disparity, base) for p in pairs],
        "calib": [_relative(p.calib, base) for p in pairs],
        "height": [p.height for p in pairs], "width": [p.width for p in pairs],
        "has_gt": [p.has_gt for p in pairs], "auto_scale": [auto_scale] * len(pairs),
    }
    write_table(pa.Table.from_pydict(columns, schema=MANIFEST_SCHEMA), path)
    return path


def read_auto_scale(path: str | os.PathLike[str]) -> float | None:
    """The scale ``?scale=auto`` resolved to in the manifest at ``path``; None when it holds no pair
    or was written for no ``scale=auto`` spec."""
    values = set(read_table(Path(path), MANIFEST_SCHEMA, "ucfnet manifest").column("auto_scale").to_pylist())
    if len(values) > 1:
        raise InputFileError(f"{path}: column 'auto_scale' holds several values {sorted(map(str, values))}"
                             " (expected one a dataset)")
    return values.pop() if values else None


def read_manifest(path: str | os.PathLike[str]) -> list[StereoPair]:
    """Read a manifest written by :func:`write_manifest`; a wrong schema is a clear error."""
    path = Path(path)
    rows = read_table(path, MANIFEST_SCHEMA, "ucfnet manifest").to_pylist()
    base = path.parent
    pairs = []
    for row in rows:
        if row["has_gt"] != (row["disparity"] is not None):
            raise InputFileError(f"{path}: pair {row['pair_id']} has has_gt={row['has_gt']} but"
                                 f" disparity={row['disparity']!r}")
        pairs.append(StereoPair(
            pair_id=row["pair_id"], dataset=row["dataset"], domain=row["domain"], split=row["split"],
            left=_absolute(row["left"], base), right=_absolute(row["right"], base),
            disparity=_absolute(row["disparity"], base), calib=_absolute(row["calib"], base),
            height=int(row["height"]), width=int(row["width"]),
        ))
    return pairs


def write_rejected(rejected: Iterable[RejectedFile], path: str | os.PathLike[str]) -> Path:
    """Write the rejected-files table (path, reason, time) atomically; returns the path."""
    rejected = list(rejected)
    columns = {
        "path": [str(r.path) for r in rejected], "reason": [r.reason for r in rejected],
        "time": [r.time for r in rejected],
    }
    path = Path(path)
    write_table(pa.Table.from_pydict(columns, schema=REJECTED_SCHEMA), path)
    return path


def read_rejected(path: str | os.PathLike[str]) -> list[RejectedFile]:
    """Read a rejected-files table written by :func:`write_rejected`."""
    rows = read_table(Path(path), REJECTED_SCHEMA, "rejected-files").to_pylist()
    return [RejectedFile(path=Path(r["path"]), reason=r["reason"], time=r["time"]) for r in rows]
