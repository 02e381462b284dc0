"""Ingest new unlabelled stereo pairs from an inbox into the DVC-tracked ``pairs:`` folder.

Layout::

    INBOX/left/<name>, INBOX/right/<name>        new pairs, matched by file name
    TARGET/left/<pair_id><ext>, TARGET/right/…   accepted pairs (``pairs:TARGET`` reads them)
    TARGET/manifest.parquet                      one row an accepted pair (:data:`INGESTED_SCHEMA`)
    QUARANTINE/<side>/<digest><ext>              rejected files, never under their inbox name
    QUARANTINE/rejected.parquet                  why each was rejected (:data:`QUARANTINE_SCHEMA`)
    TARGET/../.TARGET.ingest/                    journal + staging copies (outside the tracked folder)

``pair_id`` is :func:`ucfnet.data.pairs.pair_id_for` (content hash of both images), so the file
names in TARGET are the ids every stage uses, and an inbox name never decides a destination path.

Crash safety: accepted pairs are first copied (without following links) into a staging folder and
validated there; a journal naming them is written atomically; then each copy is renamed into place,
the manifest is rewritten atomically, and only then are the inbox files removed. A run that finds
a journal finishes that batch before looking at the inbox, so a crash at any point loses nothing
and duplicates nothing, and a pair that really is sent twice is still quarantined as a duplicate.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import json
import logging
import os
import shutil
import subprocess
import sys
from collections.abc import Callable, Iterator, Sequence
from dataclasses import asdict, dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, TypeVar

import cv2

from ucfnet.data.formats import read_image
from ucfnet.data.inbox import (
    INGESTED_SCHEMA,
    QUARANTINE_SCHEMA,
    SIDES,
    FileStamp,
    IngestBusyError,
    IngestError,
    IngestPaths,
    Rejection,
    StagedPair,
    printable,
    read_rows,
    scan_inbox,
    validate_candidates,
)
from ucfnet.data.rectification import MAX_ROW_OFFSET_PX, row_alignment
from ucfnet.data.specs import IMAGE_SUFFIXES
from ucfnet.errors import DatasetError, InputFileError
from ucfnet.io.atomic import atomic_write_text
from ucfnet.io.tables import write_rows

log = logging.getLogger("ucfnet.ingest")

JOURNAL_VERSION = 1

#: what a DVC-tracked ingest keeps under DVC inside the target folder (each with its own ``.dvc``
#: file, so the folder itself exists in every clone)
DVC_TRACKED = ("left", "right", "manifest.parquet")

T = TypeVar("T")

#: called on the target once a batch is placed and recorded, before the inbox copies are removed
#: (:func:`track_with_dvc`); an exception it raises keeps the inbox copies and the journal
Tracker = Callable[[IngestPaths], Any]






# ------------------------------------------------------------------------------------ records
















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


@dataclass(frozen=True)
class QuarantinedFile:
    """A rejected inbox entry and where it went."""

    inbox_file: str
    file: Path
    reason: str


@dataclass
class IngestReport:
    """Everything one ingest run did."""

    accepted: list[IngestedPair] = field(default_factory=list)
    recovered: list[IngestedPair] = field(default_factory=list)
    quarantined: list[QuarantinedFile] = field(default_factory=list)
    waiting: list[str] = field(default_factory=list)


# ------------------------------------------------------------------------------------- naming








# --------------------------------------------------------------------------------------- scan




# ----------------------------------------------------------------------------------- validate








# ------------------------------------------------------------------------------------- commit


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


# -------------------------------------------------------------------------------------- track


def _dvc_reason(output: str) -> str:
    lines = [line.strip() for line in output.splitlines() if line.strip()]
    errors = [line for line in lines if line.startswith("ERROR")]
    return " ".join((errors or lines)[-3:]) or "no output"


def track_with_dvc(paths: IngestPaths, root: str | os.PathLike[str]) -> list[str]:
    """``dvc add`` the target's pairs and manifest (:data:`DVC_TRACKED`) in the DVC project ``root``
    and return what was added; outside a DVC project nothing is tracked. A failed ``dvc add`` is an
    :class:`IngestError` carrying DVC's own reason."""
    root = Path(root)
    present = [paths.target / name for name in DVC_TRACKED if (paths.target / name).exists()]
    if not (root / ".dvc").is_dir() or not present:
        return []
    targets = [os.path.relpath(path, root) for path in present]
    result = subprocess.run(
        [sys.executable, "-m", "dvc", "add", *targets], cwd=root, capture_output=True, text=True,
        errors="replace", env={**os.environ, "DVC_NO_ANALYTICS": "1"}, check=False,
    )
    if result.returncode != 0:
        raise IngestError(
            f"dvc add {' '.join(targets)} failed in {root} (exit {result.returncode}):"
            f" {_dvc_reason(result.stdout + result.stderr)}; the pairs are in {paths.target} but not under"
            f" DVC, their inbox copies are kept and the next run retries"
        )
    return targets


# --------------------------------------------------------------------------------- quarantine


#: the suffix of the note that stands in quarantine for an inbox entry that was a symbolic link
LINK_NOTE_SUFFIX = ".symlink.txt"


def _quarantine_name(rejection: Rejection, is_link: bool) -> str:
    # Derived from the entry's identity (not its name alone), so a rerun after a crash picks the
    # same destination and its row is not duplicated.
    key = f"{rejection.side}/{printable(rejection.name)}|{rejection.stamp.size}|{rejection.stamp.mtime_ns}"
    key += f"|{rejection.stamp.inode}"
    digest = hashlib.sha256(key.encode("utf-8")).hexdigest()[:20]
    if is_link:
        return f"{digest}{LINK_NOTE_SUFFIX}"
    suffix = Path(rejection.name).suffix.lower()
    return f"{digest}{suffix if suffix in IMAGE_SUFFIXES else ''}"


def _quarantine_link(source: Path, destination: Path) -> None:
    """Keep a rejected symbolic link inert: a note naming its target replaces it (never followed)."""
    atomic_write_text(destination, f"an inbox entry that was a symbolic link to {printable(os.readlink(source))};"
                                   " the link was removed, its target never read\n")
    source.unlink()


def quarantine(paths: IngestPaths, rejections: Sequence[Rejection]) -> list[QuarantinedFile]:
    """Record each rejection in the table first, then move its entry (never following links)."""
    if not rejections:
        return []
    moves = []
    for rejection in rejections:
        is_link = os.path.islink(paths.inbox / rejection.side / rejection.name)
        relative = Path(rejection.side) / _quarantine_name(rejection, is_link)
        moves.append((rejection, relative))
    rows = read_rows(paths.rejected_table, QUARANTINE_SCHEMA, "rejected-files")
    present = {row["file"] for row in rows}
    now = datetime.now(timezone.utc)
    for rejection, relative in moves:
        if relative.as_posix() not in present:
            present.add(relative.as_posix())
            rows.append({"file": relative.as_posix(), "inbox_file": f"{rejection.side}/{printable(rejection.name)}",
                         "reason": rejection.reason, "time": now})
    write_rows(rows, QUARANTINE_SCHEMA, paths.rejected_table)
    done = []
    for rejection, relative in moves:
        source = paths.inbox / rejection.side / rejection.name
        destination = paths.quarantine / relative
        destination.parent.mkdir(parents=True, exist_ok=True)
        try:
            current = FileStamp.of(os.lstat(source))
        except FileNotFoundError:
            current = None
        if current == rejection.stamp:
            if os.path.islink(source):
                _quarantine_link(source, destination)
            else:
                os.replace(source, destination)
        if os.path.lexists(destination):
            done.append(QuarantinedFile(f"{rejection.side}/{printable(rejection.name)}", destination,
                                        rejection.reason))
    return done


# ------------------------------------------------------------------------------------ tables




def read_ingested(paths: IngestPaths) -> list[dict[str, Any]]:
    """Rows of the target manifest (see :data:`INGESTED_SCHEMA`)."""
    return read_rows(paths.manifest, INGESTED_SCHEMA, "ingested-pairs")


def read_quarantined(paths: IngestPaths) -> list[dict[str, Any]]:
    """Rows of the quarantine table (see :data:`QUARANTINE_SCHEMA`)."""
    return read_rows(paths.rejected_table, QUARANTINE_SCHEMA, "rejected-files")


# ----------------------------------------------------------------------------------- one run


def _direct(step: Callable[..., T]) -> Callable[..., T]:
    return step


@contextlib.contextmanager
def exclusive(paths: IngestPaths) -> Iterator[None]:
    """Hold the target's ingest lock (released by the OS even if the process is killed)."""
    paths.lock.parent.mkdir(parents=True, exist_ok=True)
    with open(paths.lock, "a") as handle:
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError as error:
            raise IngestBusyError(f"another ingest into {paths.target} is running (lock {paths.lock})") from error
        try:
            yield
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)


def ingest_inbox(
    paths: IngestPaths, *, min_age_seconds: float = 5.0, orphan_grace_seconds: float = 3600.0,
    run_step: Callable[[Callable[..., Any]], Callable[..., Any]] = _direct, track: Tracker | None = None,
) -> IngestReport:
    """One ingest run: recover, scan, validate, commit, quarantine, holding the target's lock
    (:class:`IngestBusyError` when another run holds it). ``track`` (e.g. :func:`track_with_dvc`)
    puts each committed batch under version control before its inbox copies are removed.

    ``run_step`` wraps each step before it is called (the Prefect flow makes each one a task),
    so the order of steps lives here only.
    """
    for folder in (paths.target, paths.quarantine):
        if folder.exists() and not folder.is_dir():
            raise DatasetError(f"{folder} exists and is not a folder (expected the ingest {folder.name} folder)")
    with exclusive(paths):
        return _ingest_locked(paths, min_age_seconds, orphan_grace_seconds, run_step, track)


def _ingest_locked(
    paths: IngestPaths, min_age_seconds: float, orphan_grace_seconds: float,
    run_step: Callable[[Callable[..., Any]], Callable[..., Any]], track: Tracker | None,
) -> IngestReport:
    report = IngestReport()
    report.recovered = run_step(recover)(paths, track)
    scan = run_step(scan_inbox)(paths, min_age_seconds, orphan_grace_seconds)
    validation = run_step(validate_candidates)(paths, scan.candidates)
    report.accepted = run_step(commit_pairs)(paths, validation.accepted, track)
    report.quarantined = run_step(quarantine)(paths, [*scan.rejections, *validation.rejections])
    report.waiting = [*scan.waiting, *validation.changed]
    _drop_empty(paths.staging, paths.work)
    return report


def _drop_empty(*folders: Path) -> None:
    for folder in folders:
        if folder.is_dir() and not any(folder.iterdir()):
            folder.rmdir()
