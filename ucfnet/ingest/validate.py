"""Validate candidates: copy each into staging (never following links), check that both images
decode with equal sizes of at least :data:`MIN_PAIR_SIDE` px a side and that the pair is new.
The staging copies are what :mod:`ucfnet.ingest.commit` commits."""

from __future__ import annotations

import os
import shutil
import stat
import uuid
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from tqdm import tqdm

from ucfnet.data.pairs import TARGET_DOMAIN, make_pair
from ucfnet.data.rescale import MIN_INPUT_SIDE as MIN_PAIR_SIDE
from ucfnet.errors import InputFileError
from ucfnet.ingest.paths import SIDES, IngestPaths
from ucfnet.ingest.scan import Candidate, FileStamp, Rejection, printable
from ucfnet.ingest.tables import read_ingested_ids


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
class Validation:
    """Outcome of :func:`validate_candidates`."""

    accepted: list[StagedPair] = field(default_factory=list)
    rejections: list[Rejection] = field(default_factory=list)
    changed: list[str] = field(default_factory=list)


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
