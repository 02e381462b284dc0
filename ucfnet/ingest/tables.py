"""The ingest's two tables: the target manifest and the quarantine table, and their reader."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq

from ucfnet.ingest.paths import IngestError, IngestPaths

INGESTED_SCHEMA = pa.schema([
    pa.field("pair_id", pa.string(), nullable=False),
    pa.field("left", pa.string(), nullable=False),     # relative to TARGET, POSIX separators
    pa.field("right", pa.string(), nullable=False),
    pa.field("height", pa.int32(), nullable=False),
    pa.field("width", pa.int32(), nullable=False),
    pa.field("source_name", pa.string(), nullable=False),  # inbox file name, provenance only
    pa.field("ingested_at", pa.timestamp("us", tz="UTC"), nullable=False),
])

QUARANTINE_SCHEMA = pa.schema([
    pa.field("file", pa.string(), nullable=False),        # relative to QUARANTINE
    pa.field("inbox_file", pa.string(), nullable=False),  # <side>/<name> as it was in the inbox
    pa.field("reason", pa.string(), nullable=False),
    pa.field("time", pa.timestamp("us", tz="UTC"), nullable=False),
])


def read_rows(path: Path, schema: pa.Schema, what: str) -> list[dict[str, Any]]:
    if not path.is_file():
        return []
    try:
        table = pq.read_table(path)
    except (pa.ArrowException, OSError) as error:
        raise IngestError(f"{path}: unreadable Parquet ({error}); expected the {what} table") from error
    if not table.schema.equals(schema, check_metadata=False):
        raise IngestError(f"{path}: columns {table.schema.names} do not match the {what} table"
                          f" (expected {schema.names})")
    return table.to_pylist()


def read_ingested(paths: IngestPaths) -> list[dict[str, Any]]:
    """Rows of the target manifest (see :data:`INGESTED_SCHEMA`)."""
    return read_rows(paths.manifest, INGESTED_SCHEMA, "ingested-pairs")


def read_quarantined(paths: IngestPaths) -> list[dict[str, Any]]:
    """Rows of the quarantine table (see :data:`QUARANTINE_SCHEMA`)."""
    return read_rows(paths.rejected_table, QUARANTINE_SCHEMA, "rejected-files")


def read_ingested_ids(paths: IngestPaths) -> set[str]:
    """Pair ids already in the target manifest (empty when there is none yet)."""
    return {row["pair_id"] for row in read_rows(paths.manifest, INGESTED_SCHEMA, "ingested-pairs")}
