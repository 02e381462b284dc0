"""Commit a validated batch in one crash-safe transaction: journal, place, record, track, clean up.

A journal naming the batch is written atomically first; then each staged copy is renamed into
place, the manifest is rewritten atomically, the batch is tracked (:mod:`ucfnet.ingest.track`),
and only then are the inbox files removed. :func:`recover` finishes a journal a crash left.
"""

from __future__ import annotations

import json
import logging
import os
import shutil
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import cv2

from ucfnet.data.formats import read_image
from ucfnet.data.rectification import MAX_ROW_OFFSET_PX, row_alignment
from ucfnet.errors import InputFileError
from ucfnet.ingest.paths import SIDES, IngestError, IngestPaths
from ucfnet.ingest.scan import FileStamp, printable
from ucfnet.ingest.tables import INGESTED_SCHEMA, read_rows
from ucfnet.ingest.validate import StagedPair
from ucfnet.io.atomic import atomic_write_text
from ucfnet.io.tables import write_rows

log = logging.getLogger("ucfnet.ingest")

JOURNAL_VERSION = 1

#: called on the target once a batch is placed and recorded, before the inbox copies are removed
#: (:func:`track_with_dvc`); an exception it raises keeps the inbox copies and the journal
Tracker = Callable[[IngestPaths], Any]


@dataclass(frozen=True)
class IngestedPair:
    """A pair now in the target folder and its manifest; ``row_offset_px`` is its rectification
    check (:mod:`ucfnet.data.rectification`: median vertical offset of matched ORB features, None
    when too few matched), reported so an unrectified camera is seen at once."""

    pair_id: str
    name: str
    left: Path
    right: Path
    height: int
    width: int
    row_offset_px: float | None = None

    @property
    def rectified(self) -> bool:
        """Whether its rows line up within the check's limit (or could not be judged)."""
        return self.row_offset_px is None or self.row_offset_px <= MAX_ROW_OFFSET_PX


def write_journal(paths: IngestPaths, accepted: Sequence[StagedPair]) -> None:
    """Record the batch about to be committed, atomically, so a crash can be finished later."""
    payload = {"version": JOURNAL_VERSION, "pairs": [asdict(pair) for pair in accepted]}
    atomic_write_text(paths.journal, json.dumps(payload, indent=1))


def read_journal(paths: IngestPaths) -> list[StagedPair]:
    """The batch an interrupted run was committing (empty when it finished)."""
    if not paths.journal.is_file():
        return []
    try:
        payload = json.loads(paths.journal.read_text("utf-8"))
        if payload.get("version") != JOURNAL_VERSION:
            raise ValueError(f"version {payload.get('version')}, expected {JOURNAL_VERSION}")
        return [
            StagedPair(**{**entry, "left": FileStamp(**entry["left"]), "right": FileStamp(**entry["right"])})
            for entry in payload["pairs"]
        ]
    except (ValueError, KeyError, TypeError) as error:
        raise IngestError(f"ingest journal {paths.journal} is unreadable ({error}); inspect it, then delete"
                          " it to start over (the inbox still holds every uncommitted pair)") from error


def _destination(paths: IngestPaths, pair: StagedPair, side: str) -> Path:
    suffix = pair.suffix_left if side == "left" else pair.suffix_right
    return paths.target / side / f"{pair.pair_id}{suffix}"


def _place(paths: IngestPaths, pair: StagedPair) -> bool:
    """Rename the staged copies into place; True when both are there (already or now)."""
    for side in SIDES:
        destination = _destination(paths, pair, side)
        staged = Path(pair.staged_left if side == "left" else pair.staged_right)
        if destination.is_file():
            continue
        if not staged.is_file():
            return False
        destination.parent.mkdir(parents=True, exist_ok=True)
        os.replace(staged, destination)
    return True


def _remove_from_inbox(paths: IngestPaths, pair: StagedPair) -> None:
    """Delete the inbox files of a committed pair unless they were replaced since the scan."""
    for side, stamp in (("left", pair.left), ("right", pair.right)):
        source = paths.inbox / side / pair.name
        try:
            current = FileStamp.of(os.lstat(source))
        except FileNotFoundError:
            continue
        if current == stamp:
            source.unlink()


def append_manifest(paths: IngestPaths, pairs: Sequence[StagedPair]) -> None:
    """Add rows for ``pairs`` not yet in the manifest, rewriting it atomically."""
    rows = read_rows(paths.manifest, INGESTED_SCHEMA, "ingested-pairs")
    present = {row["pair_id"] for row in rows}
    now = datetime.now(timezone.utc)
    for pair in pairs:
        if pair.pair_id in present:
            continue
        present.add(pair.pair_id)
        rows.append({
            "pair_id": pair.pair_id,
            "left": _destination(paths, pair, "left").relative_to(paths.target).as_posix(),
            "right": _destination(paths, pair, "right").relative_to(paths.target).as_posix(),
            "height": pair.height, "width": pair.width, "source_name": printable(pair.name),
            "ingested_at": now,
        })
    write_rows(rows, INGESTED_SCHEMA, paths.manifest)


def commit_pairs(
    paths: IngestPaths, accepted: Sequence[StagedPair], track: Tracker | None = None,
) -> list[IngestedPair]:
    """Journal, place, record, ``track`` and clean up a validated batch; safe to call again after a
    crash. The inbox copies are removed only after ``track`` returned, so a failed ``dvc add``
    loses nothing (the journal stays, and the next run retries)."""
    if not accepted:
        return []
    write_journal(paths, accepted)
    placed = [pair for pair in accepted if _place(paths, pair)]
    append_manifest(paths, placed)
    if track is not None and placed:
        track(paths)
    for pair in placed:
        _remove_from_inbox(paths, pair)
    for pair in accepted:
        shutil.rmtree(Path(pair.staged_left).parent, ignore_errors=True)
    paths.journal.unlink()
    return [_ingested(paths, pair) for pair in placed]


def _ingested(paths: IngestPaths, pair: StagedPair) -> IngestedPair:
    left, right = _destination(paths, pair, "left"), _destination(paths, pair, "right")
    try:
        offset = row_alignment(read_image(left), read_image(right)).offset_px
    except (cv2.error, InputFileError) as error:  # a report's figure: it must not fail a committed batch
        log.warning("%s: rectification check failed (%s); its row offset is not reported", pair.name, error)
        offset = None
    return IngestedPair(pair_id=pair.pair_id, name=printable(pair.name), left=left, right=right,
                        height=pair.height, width=pair.width, row_offset_px=offset)


def recover(paths: IngestPaths, track: Tracker | None = None) -> list[IngestedPair]:
    """Finish the batch of an interrupted run (if any) and drop stale staging copies."""
    pending = read_journal(paths)
    recovered = commit_pairs(paths, pending, track)
    if paths.journal.is_file():  # a journal of an empty batch
        paths.journal.unlink()
    if paths.staging.is_dir():
        shutil.rmtree(paths.staging)
    return recovered
