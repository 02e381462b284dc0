"""Parquet tables with explicit schemas: atomic writes, reads that check the schema."""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq

from ucfnet.errors import InputFileError
from ucfnet.io.atomic import atomic_path

PathLike = str | os.PathLike[str]


def write_table(table: pa.Table, path: PathLike) -> Path:
    """Write ``table`` to ``path`` atomically (temporary file, then rename)."""
    with atomic_path(path, suffix=".parquet") as tmp:
        pq.write_table(table, tmp)
    return Path(path)


def write_rows(rows: Sequence[Mapping[str, Any]], schema: pa.Schema, path: PathLike) -> pa.Table:
    """Write ``rows`` (one mapping a row) as a table of exactly ``schema``, atomically; returns the table."""
    table = pa.Table.from_pylist(list(rows), schema=schema)
    write_table(table, path)
    return table


def read_table(path: PathLike, schema: pa.Schema, what: str) -> pa.Table:
    """Read ``path`` and check it holds every column of ``schema`` with its type.

    Returns the table restricted to the schema's columns, in its order; any problem is one
    :class:`InputFileError` naming the file and saying it should have been a ``what`` table.
    """
    path = Path(path)
    if not path.is_file():
        raise InputFileError(f"{path}: file not found (expected a {what} table in Parquet)")
    try:
        table = pq.read_table(path)
    except (pa.ArrowException, OSError) as error:
        raise InputFileError(f"{path}: unreadable Parquet ({error}); expected a {what} table") from error
    problems = []
    for field in schema:
        if field.name not in table.schema.names:
            problems.append(f"missing column {field.name!r}")
        elif not table.schema.field(field.name).type.equals(field.type):
            problems.append(f"column {field.name!r} is {table.schema.field(field.name).type}, expected {field.type}")
    if problems:
        raise InputFileError(f"{path}: not a {what} table ({'; '.join(problems)})")
    return table.select(schema.names)
