"""Quarantine rejected inbox entries: record each in the table first, then move it (never following links)."""

from __future__ import annotations

import hashlib
import os
from collections.abc import Sequence
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path

from ucfnet.data.specs import IMAGE_SUFFIXES
from ucfnet.ingest.paths import IngestPaths
from ucfnet.ingest.scan import FileStamp, Rejection, printable
from ucfnet.ingest.tables import QUARANTINE_SCHEMA, read_rows
from ucfnet.io.atomic import atomic_write_text
from ucfnet.io.tables import write_rows


@dataclass(frozen=True)
class QuarantinedFile:
    """A rejected inbox entry and where it went."""

    inbox_file: str
    file: Path
    reason: str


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
