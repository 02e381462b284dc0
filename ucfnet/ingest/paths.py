"""Where an ingest reads and writes (:class:`IngestPaths`), and the errors of an unusable folder."""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

from ucfnet.errors import InputFileError

SIDES = ("left", "right")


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
