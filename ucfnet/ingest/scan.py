"""Scan the inbox: list its entries without following links or reading any image.

A left/right pair of regular files with a safe, matching name is a :class:`Candidate`; anything
else is a :class:`Rejection` for :mod:`ucfnet.ingest.quarantine`; entries still young (maybe
uploading) or without their partner yet are left waiting.
"""

from __future__ import annotations

import os
import stat
import time
from dataclasses import dataclass, field
from pathlib import Path

from ucfnet.data.specs import IMAGE_SUFFIXES
from ucfnet.ingest.paths import SIDES, IngestError, IngestPaths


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


@dataclass
class InboxScan:
    """What :func:`scan_inbox` found: pairs to validate, entries to reject, names left waiting."""

    candidates: list[Candidate] = field(default_factory=list)
    rejections: list[Rejection] = field(default_factory=list)
    waiting: list[str] = field(default_factory=list)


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
