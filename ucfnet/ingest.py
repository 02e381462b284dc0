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
import os
import shutil
import stat
import time
import uuid
from collections.abc import Callable, Iterator, Sequence
from dataclasses import asdict, dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, TypeVar

import pyarrow as pa
import pyarrow.parquet as pq
from tqdm import tqdm

from ucfnet.data.pairs import TARGET_DOMAIN, make_pair
from ucfnet.data.specs import IMAGE_SUFFIXES
from ucfnet.errors import DatasetError, InputFileError
from ucfnet.io.atomic import atomic_write_text
from ucfnet.io.tables import write_rows

SIDES = ("left", "right")
JOURNAL_VERSION = 1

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

T = TypeVar("T")


class IngestError(InputFileError):
    """The inbox, target or quarantine folder cannot be used as given."""


class IngestBusyError(IngestError):
    """Another ingest into the same target folder is running."""


# ------------------------------------------------------------------------------------ records


@dataclass(frozen=True)
class IngestPaths:
    """Where an ingest reads and writes; ``work`` holds the journal and staging copies."""

    inbox: Path
    target: Path
    quarantine: Path

    @classmethod
    def under(cls, root: str | os.PathLike[str], inbox: str = "data/inbox", target: str = "data/ingested",
              quarantine: str = "data/quarantine") -> IngestPaths:
        """Paths relative to a project ``root`` (absolute ones are kept)."""
        root = Path(root)
        return cls(inbox=root / inbox, target=root / target, quarantine=root / quarantine)

    @property
    def work(self) -> Path:
        # A sibling of the target, so renames stay on one filesystem and DVC never hashes it.
        return self.target.parent / f".{self.target.name}.ingest"

    @property
    def lock(self) -> Path:
        return self.target.parent / f".{self.target.name}.ingest.lock"

    @property
    def journal(self) -> Path:
        return self.work / "journal.json"

    @property
    def staging(self) -> Path:
        return self.work / "staging"

    @property
    def manifest(self) -> Path:
        return self.target / "manifest.parquet"

    @property
    def rejected_table(self) -> Path:
        return self.quarantine / "rejected.parquet"


@dataclass(frozen=True)
class FileStamp:
    """What ``lstat`` said about an inbox entry; a changed stamp means someone replaced the file."""

    size: int
    mtime_ns: int
    inode: int

    @classmethod
    def of(cls, st: os.stat_result) -> FileStamp:
        return cls(size=st.st_size, mtime_ns=st.st_mtime_ns, inode=st.st_ino)


@dataclass(frozen=True)
class Candidate:
    """A left/right pair of regular files in the inbox with a safe, matching name."""

    name: str
    left: FileStamp
    right: FileStamp


@dataclass(frozen=True)
class Rejection:
    """One inbox entry that goes to quarantine, and why."""

    side: str
    name: str
    reason: str
    stamp: FileStamp


@dataclass(frozen=True)
class StagedPair:
    """A validated pair copied into staging, waiting to be renamed into the target."""

    pair_id: str
    name: str
    suffix_left: str
    suffix_right: str
    staged_left: str
    staged_right: str
    left: FileStamp
    right: FileStamp
    height: int
    width: int


@dataclass
class InboxScan:
    """What :func:`scan_inbox` found: pairs to validate, entries to reject, names left waiting."""

    candidates: list[Candidate] = field(default_factory=list)
    rejections: list[Rejection] = field(default_factory=list)
    waiting: list[str] = field(default_factory=list)


@dataclass
class Validation:
    """Outcome of :func:`validate_candidates`."""

    accepted: list[StagedPair] = field(default_factory=list)
    rejections: list[Rejection] = field(default_factory=list)
    changed: list[str] = field(default_factory=list)


@dataclass(frozen=True)
class IngestedPair:
    """A pair now in the target folder and its manifest."""

    pair_id: str
    name: str
    left: Path
    right: Path
    height: int
    width: int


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


def printable(name: str) -> str:
    """A name as text that Parquet and logs accept (undecodable bytes become escapes)."""
    return name.encode("utf-8", "surrogateescape").decode("utf-8", "backslashreplace")


def name_problem(name: str) -> str | None:
    """Why an inbox file name is unsafe to accept, or ``None`` when it is fine."""
    if not name:
        return "empty file name"
    if name.startswith(".") or os.path.isabs(name):
        return "file name starts with a dot or is an absolute path"
    if ".." in name:
        return "file name contains '..'"
    separators = {"/", "\\", os.sep} | ({os.altsep} if os.altsep else set())
    if any(sep in name for sep in separators):
        return "file name contains a path separator"
    if any(ord(ch) < 32 or ord(ch) == 127 for ch in name):
        return "file name contains control characters"
    if printable(name) != name:
        return "file name is not valid UTF-8"
    if Path(name).suffix.lower() not in IMAGE_SUFFIXES:
        return f"unsupported image type (expected one of {', '.join(IMAGE_SUFFIXES)})"
    return None


def _side_dir(paths: IngestPaths, side: str) -> Path | None:
    folder = paths.inbox / side
    if not os.path.lexists(folder):
        return None
    if folder.is_symlink() or not folder.is_dir():
        raise IngestError(f"inbox folder {folder} is a link or not a folder (expected a real folder of images)")
    real_inbox, real_side = os.path.realpath(paths.inbox), os.path.realpath(folder)
    if os.path.commonpath([real_inbox, real_side]) != real_inbox:
        raise IngestError(f"inbox folder {folder} resolves outside the inbox {paths.inbox}")
    return folder


# --------------------------------------------------------------------------------------- scan


def scan_inbox(
    paths: IngestPaths, min_age_seconds: float = 5.0, orphan_grace_seconds: float = 3600.0,
    now: float | None = None,
) -> InboxScan:
    """List the inbox without following links or reading any image.

    Entries younger than ``min_age_seconds`` are left alone (they may still be uploading); a file
    whose partner on the other side is missing waits ``orphan_grace_seconds`` before rejection.
    """
    now = time.time() if now is None else now
    entries: dict[str, dict[str, os.stat_result]] = {side: {} for side in SIDES}
    scan = InboxScan()
    for side in SIDES:
        folder = _side_dir(paths, side)
        if folder is None:
            continue
        with os.scandir(folder) as listing:
            for entry in listing:
                st = entry.stat(follow_symlinks=False)
                if now - st.st_mtime < min_age_seconds:
                    scan.waiting.append(f"{side}/{printable(entry.name)}")
                    continue
                problem = name_problem(entry.name)
                if problem is None and stat.S_ISLNK(st.st_mode):
                    problem = "symbolic link (links are never followed)"
                elif problem is None and not stat.S_ISREG(st.st_mode):
                    problem = "not a regular file"
                if problem is not None:
                    scan.rejections.append(Rejection(side, entry.name, problem, FileStamp.of(st)))
                else:
                    entries[side][entry.name] = st
    left, right = entries["left"], entries["right"]
    for name in sorted(set(left) | set(right)):
        if name in left and name in right:
            scan.candidates.append(Candidate(name, FileStamp.of(left[name]), FileStamp.of(right[name])))
            continue
        side, other = ("left", "right") if name in left else ("right", "left")
        st = entries[side][name]
        if now - st.st_mtime < orphan_grace_seconds:
            scan.waiting.append(f"{side}/{printable(name)}")
        else:
            scan.rejections.append(Rejection(side, name, f"no {other} image of the same name", FileStamp.of(st)))
    scan.rejections.sort(key=lambda r: (r.side, r.name))
    return scan


# ----------------------------------------------------------------------------------- validate


def _copy_nofollow(source: Path, stamp: FileStamp, destination: Path) -> bool:
    """Copy a regular file without following links; False when it changed since the scan."""
    try:
        fd = os.open(source, os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0))
    except OSError:
        return False
    with os.fdopen(fd, "rb") as reader:
        st = os.fstat(reader.fileno())
        if not stat.S_ISREG(st.st_mode) or FileStamp.of(st) != stamp:
            return False
        with open(destination, "wb") as writer:
            shutil.copyfileobj(reader, writer, 1 << 20)
            writer.flush()
            os.fsync(writer.fileno())
    return True


def read_ingested_ids(paths: IngestPaths) -> set[str]:
    """Pair ids already in the target manifest (empty when there is none yet)."""
    return {row["pair_id"] for row in _read_rows(paths.manifest, INGESTED_SCHEMA, "ingested-pairs")}


def validate_candidates(paths: IngestPaths, candidates: Sequence[Candidate]) -> Validation:
    """Copy each candidate into staging, check both images decode with equal sizes and that the
    pair is not already ingested (by content hash); the copies are what gets committed."""
    known = read_ingested_ids(paths)
    paths.staging.mkdir(parents=True, exist_ok=True)
    result = Validation()
    for candidate in tqdm(candidates, desc="validating pairs", disable=None, leave=False):
        slot = paths.staging / uuid.uuid4().hex
        slot.mkdir()
        suffixes = {side: Path(candidate.name).suffix.lower() for side in SIDES}
        staged = {side: slot / f"{side}{suffixes[side]}" for side in SIDES}
        stamps = {"left": candidate.left, "right": candidate.right}
        if not all(_copy_nofollow(paths.inbox / side / candidate.name, stamps[side], staged[side])
                   for side in SIDES):
            shutil.rmtree(slot, ignore_errors=True)
            result.changed.append(printable(candidate.name))
            continue
        reason = None
        try:
            pair = make_pair(staged["left"], staged["right"], dataset="pairs", domain=TARGET_DOMAIN,
                             split="unlabelled")
        except InputFileError as error:
            reason = str(error)
            for side in SIDES:  # name the inbox file, not the staging copy
                reason = reason.replace(str(staged[side]), f"{side}/{candidate.name}")
        else:
            if pair.pair_id in known:
                reason = f"duplicate of already ingested pair {pair.pair_id} (same image content)"
        if reason is not None:
            shutil.rmtree(slot, ignore_errors=True)
            result.rejections.extend(Rejection(side, candidate.name, reason, stamps[side]) for side in SIDES)
            continue
        known.add(pair.pair_id)
        result.accepted.append(StagedPair(
            pair_id=pair.pair_id, name=candidate.name, suffix_left=suffixes["left"],
            suffix_right=suffixes["right"], staged_left=str(staged["left"]), staged_right=str(staged["right"]),
            left=candidate.left, right=candidate.right, height=pair.height, width=pair.width,
        ))
    return result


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
    rows = _read_rows(paths.manifest, INGESTED_SCHEMA, "ingested-pairs")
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


def commit_pairs(paths: IngestPaths, accepted: Sequence[StagedPair]) -> list[IngestedPair]:
    """Journal, place, record and clean up a validated batch; safe to call again after a crash."""
    if not accepted:
        return []
    write_journal(paths, accepted)
    placed = [pair for pair in accepted if _place(paths, pair)]
    append_manifest(paths, placed)
    for pair in placed:
        _remove_from_inbox(paths, pair)
    for pair in accepted:
        shutil.rmtree(Path(pair.staged_left).parent, ignore_errors=True)
    paths.journal.unlink()
    return [
        IngestedPair(pair_id=p.pair_id, name=printable(p.name), left=_destination(paths, p, "left"),
                     right=_destination(paths, p, "right"), height=p.height, width=p.width)
        for p in placed
    ]


def recover(paths: IngestPaths) -> list[IngestedPair]:
    """Finish the batch of an interrupted run (if any) and drop stale staging copies."""
    pending = read_journal(paths)
    recovered = commit_pairs(paths, pending)
    if paths.journal.is_file():  # a journal of an empty batch
        paths.journal.unlink()
    if paths.staging.is_dir():
        shutil.rmtree(paths.staging)
    return recovered


# --------------------------------------------------------------------------------- quarantine


def _quarantine_name(rejection: Rejection) -> str:
    # Derived from the entry's identity (not its name alone), so a rerun after a crash picks the
    # same destination and its row is not duplicated.
    key = f"{rejection.side}/{printable(rejection.name)}|{rejection.stamp.size}|{rejection.stamp.mtime_ns}"
    key += f"|{rejection.stamp.inode}"
    digest = hashlib.sha256(key.encode("utf-8")).hexdigest()[:20]
    suffix = Path(rejection.name).suffix.lower()
    return f"{digest}{suffix if suffix in IMAGE_SUFFIXES else ''}"


def quarantine(paths: IngestPaths, rejections: Sequence[Rejection]) -> list[QuarantinedFile]:
    """Record each rejection in the table first, then move its entry (never following links)."""
    if not rejections:
        return []
    moves = []
    for rejection in rejections:
        relative = Path(rejection.side) / _quarantine_name(rejection)
        moves.append((rejection, relative))
    rows = _read_rows(paths.rejected_table, QUARANTINE_SCHEMA, "rejected-files")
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
            os.replace(source, destination)  # renames the link itself, not its target
        if os.path.lexists(destination):
            done.append(QuarantinedFile(f"{rejection.side}/{printable(rejection.name)}", destination,
                                        rejection.reason))
    return done


# ------------------------------------------------------------------------------------ tables


def _read_rows(path: Path, schema: pa.Schema, what: str) -> list[dict[str, Any]]:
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
    return _read_rows(paths.manifest, INGESTED_SCHEMA, "ingested-pairs")


def read_quarantined(paths: IngestPaths) -> list[dict[str, Any]]:
    """Rows of the quarantine table (see :data:`QUARANTINE_SCHEMA`)."""
    return _read_rows(paths.rejected_table, QUARANTINE_SCHEMA, "rejected-files")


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
    run_step: Callable[[Callable[..., Any]], Callable[..., Any]] = _direct,
) -> IngestReport:
    """One ingest run: recover, scan, validate, commit, quarantine, holding the target's lock
    (:class:`IngestBusyError` when another run holds it).

    ``run_step`` wraps each step before it is called (the Prefect flow makes each one a task),
    so the order of steps lives here only.
    """
    for folder in (paths.target, paths.quarantine):
        if folder.exists() and not folder.is_dir():
            raise DatasetError(f"{folder} exists and is not a folder (expected the ingest {folder.name} folder)")
    with exclusive(paths):
        return _ingest_locked(paths, min_age_seconds, orphan_grace_seconds, run_step)


def _ingest_locked(
    paths: IngestPaths, min_age_seconds: float, orphan_grace_seconds: float,
    run_step: Callable[[Callable[..., Any]], Callable[..., Any]],
) -> IngestReport:
    report = IngestReport()
    report.recovered = run_step(recover)(paths)
    scan = run_step(scan_inbox)(paths, min_age_seconds, orphan_grace_seconds)
    validation = run_step(validate_candidates)(paths, scan.candidates)
    report.accepted = run_step(commit_pairs)(paths, validation.accepted)
    report.quarantined = run_step(quarantine)(paths, [*scan.rejections, *validation.rejections])
    report.waiting = [*scan.waiting, *validation.changed]
    _drop_empty(paths.staging, paths.work)
    return report


def _drop_empty(*folders: Path) -> None:
    for folder in folders:
        if folder.is_dir() and not any(folder.iterdir()):
            folder.rmdir()
