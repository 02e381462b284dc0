"""Parquet manifests and the rejected-files table."""

from __future__ import annotations

import shutil
from datetime import datetime, timezone
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from ucfnet.data.manifest import MANIFEST_SCHEMA, read_manifest, read_rejected, reject, write_manifest, write_rejected
from ucfnet.data.pairs import StereoPair
from ucfnet.errors import InputFileError


def _pairs(root: Path) -> list[StereoPair]:
    return [
        StereoPair(pair_id="0123456789abcdef", dataset="middlebury", domain="target", split="train",
                   left=root / "data" / "a" / "im0.png", right=root / "data" / "a" / "im1.png",
                   disparity=root / "data" / "a" / "disp0GT.pfm", calib=root / "data" / "a" / "calib.txt",
                   height=6, width=8),
        StereoPair(pair_id="fedcba9876543210", dataset="pairs", domain="target", split="unlabelled",
                   left=root / "data" / "l" / "1.png", right=root / "data" / "r" / "1.png",
                   disparity=None, calib=None, height=10, width=12),
    ]


def test_manifest_round_trip_with_explicit_schema(tmp_path):
    pairs = _pairs(tmp_path)
    path = write_manifest(pairs, tmp_path / "manifests" / "x.parquet")
    table = pq.read_table(path)
    assert table.schema.equals(MANIFEST_SCHEMA, check_metadata=False)
    assert table.column("has_gt").to_pylist() == [True, False]
    assert table.column("left").to_pylist()[0] == "../data/a/im0.png"  # stored relative
    assert read_manifest(path) == pairs
    assert not list((tmp_path / "manifests").glob(".*"))  # no temporary files left behind


def test_manifest_survives_moving_the_tree(tmp_path):
    write_manifest(_pairs(tmp_path / "repo"), tmp_path / "repo" / "manifests" / "x.parquet")
    shutil.move(tmp_path / "repo", tmp_path / "moved")
    pairs = read_manifest(tmp_path / "moved" / "manifests" / "x.parquet")
    assert pairs == _pairs(tmp_path / "moved")


def test_empty_manifest(tmp_path):
    assert read_manifest(write_manifest([], tmp_path / "e.parquet")) == []


def test_manifest_with_wrong_schema_is_a_clear_error(tmp_path):
    path = tmp_path / "bad.parquet"
    pq.write_table(pa.table({"pair_id": ["a"], "height": ["six"]}), path)
    with pytest.raises(InputFileError, match="missing column 'left'") as info:
        read_manifest(path)
    assert str(path) in str(info.value) and "column 'height' is string, expected int32" in str(info.value)
    (tmp_path / "junk.parquet").write_bytes(b"not parquet")
    with pytest.raises(InputFileError, match="unreadable Parquet"):
        read_manifest(tmp_path / "junk.parquet")
    with pytest.raises(InputFileError, match="not found"):
        read_manifest(tmp_path / "none.parquet")


def test_rejected_table_round_trip(tmp_path):
    rejected = [reject(tmp_path / "left" / "x.png", "unreadable"),
                reject(tmp_path / "left" / "y.png", "size mismatch")]
    path = write_rejected(rejected, tmp_path / "rejected.parquet")
    back = read_rejected(path)
    assert [(r.path, r.reason) for r in back] == [(r.path, r.reason) for r in rejected]
    assert all(r.time.tzinfo is not None and r.time <= datetime.now(timezone.utc) for r in back)
    assert pq.read_schema(path).field("time").type == pa.timestamp("us", tz="UTC")
