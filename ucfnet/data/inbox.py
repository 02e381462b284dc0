"""The inbox of new unlabelled pairs: where an ingest reads and writes, scanning, and validation.

:mod:`ucfnet.ingest` moves what this module accepts into the target folder in one crash-safe
transaction; nothing here writes outside the ingest's own staging folder.
"""

from __future__ import annotations

import os
import shutil
import stat
import time
import uuid
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq
from tqdm import tqdm

from ucfnet.data.pairs import TARGET_DOMAIN, make_pair
from ucfnet.data.specs import IMAGE_SUFFIXES
from ucfnet.errors import InputFileError

SIDES = ("left", "right")
#: the smallest image side a pair may have: the stereo network's coarsest feature level is 1/32 of
#: the input (its cost volumes at 1/8, 1/16 and 1/32), so a side below 32 px has no pixel there
MIN_PAIR_SIDE = 32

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


class IngestError(InputFileError):
    """The inbox, target or quarantine folder cannot be used as given."""


class IngestBusyError(IngestError):
    """Another ingest into the same target folder is running."""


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
    return {row["pair_id"] for row in read_rows(paths.manifest, INGESTED_SCHEMA, "ingested-pairs")}


def validate_candidates(paths: IngestPaths, candidates: Sequence[Candidate]) -> Validation:
    """Copy each candidate into staging, check both images decode with equal sizes of at least
    :data:`MIN_PAIR_SIDE` px a side and that the pair is not already ingested (by content hash); the
    copies are what gets committed."""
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
            if min(pair.height, pair.width) < MIN_PAIR_SIDE:
                reason = (f"{pair.width}x{pair.height} px: a side below {MIN_PAIR_SIDE} px, smaller than the stereo"
                          f" network's coarsest level (1/32 of the input); expected at least {MIN_PAIR_SIDE} px a side")
            elif pair.pair_id in known:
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
