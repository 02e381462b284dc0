"""One ingest run: recover, scan, validate, commit, quarantine, holding the target's lock.

The order of the steps lives here only; the Prefect flow (``flows/ingest.py``) passes ``run_step``
to make each step a task.
"""

from __future__ import annotations

import contextlib
import fcntl
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

from ucfnet.errors import DatasetError
from ucfnet.ingest.commit import IngestedPair, Tracker, commit_pairs, recover
from ucfnet.ingest.paths import IngestBusyError, IngestPaths
from ucfnet.ingest.quarantine import QuarantinedFile, quarantine
from ucfnet.ingest.scan import scan_inbox
from ucfnet.ingest.validate import validate_candidates

T = TypeVar("T")


@dataclass
class IngestReport:
    """Everything one ingest run did."""

    accepted: list[IngestedPair] = field(default_factory=list)
    recovered: list[IngestedPair] = field(default_factory=list)
    quarantined: list[QuarantinedFile] = field(default_factory=list)
    waiting: list[str] = field(default_factory=list)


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
