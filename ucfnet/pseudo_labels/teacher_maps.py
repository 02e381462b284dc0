"""A teacher's disparity maps as a round's label source: a folder of precomputed maps, found and checked.

A user who has a better teacher than the round's own network (a large zero-shot model run on a GPU
elsewhere, say) hands its output in as a folder::

    <maps>/<key>.pfm|.png|.npy          the teacher's left-view disparity of each pair
    <maps>/right/<key>.pfm|.png|.npy    optional: its right-view disparity (its own left-right check)

``<key>`` is the pair's id, or its left image's file stem where no other pair of the round shares
that stem. Maps are PFM, KITTI uint16 PNG (disparity × 256) or a 2-D float ``.npy``, at the pair's
input resolution (the image's own size, whatever scale the network sees it at). 0, negative or
``inf`` pixels carry no label; a NaN, a map of the wrong size or a missing map is one error naming
the file, before any label is written.
"""

from __future__ import annotations

import os
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ucfnet.config import TeacherParams
from ucfnet.data.classical_stereo import lrc_discrepancy
from ucfnet.data.formats import read_disparity
from ucfnet.data.pairs import StereoPair
from ucfnet.errors import InputFileError

PathLike = str | os.PathLike[str]

#: the map formats a teacher folder may hold
MAP_SUFFIXES = (".pfm", ".png", ".npy")
#: the subfolder of the right-view maps
RIGHT_FOLDER = "right"


@dataclass(frozen=True)
class TeacherView:
    """One pair as the teacher sees it: its left-view disparity (0 = none), its left-right discrepancy in
    px where the tests need it (``inf`` where the check cannot be made), and the tests its labels pass."""

    disparity: np.ndarray
    discrepancy: np.ndarray | None
    tests: TeacherParams


def _index(folder: Path) -> dict[str, Path]:
    """Map stem → file; two files with one stem (``a.pfm`` and ``a.npy``) are an error."""
    files: dict[str, Path] = {}
    for path in sorted(folder.iterdir()):
        if not path.is_file() or path.suffix.lower() not in MAP_SUFFIXES:
            continue
        if path.stem in files:
            raise InputFileError(f"{folder}: two teacher maps for {path.stem!r}: {files[path.stem].name} and"
                                 f" {path.name} (keep one)")
        files[path.stem] = path
    return files


@dataclass(frozen=True)
class TeacherFolder:
    """A teacher folder indexed once: its left-view maps and (maybe empty) right-view maps by stem."""

    root: Path
    left: dict[str, Path]
    right: dict[str, Path]

    @classmethod
    def open(cls, root: PathLike) -> TeacherFolder:
        """Index ``root``; a missing folder, or one without a single map, is an error naming it."""
        root = Path(root)
        if not root.is_dir():
            raise InputFileError(f"{root}: no such teacher folder (expected a folder of the teacher's disparity"
                                 f" maps, {', '.join(MAP_SUFFIXES)}, one per pair)")
        left = _index(root)
        if not left:
            raise InputFileError(f"{root}: the teacher folder holds no map ({', '.join(MAP_SUFFIXES)}, named by"
                                 " pair id or left image stem)")
        right_dir = root / RIGHT_FOLDER
        return cls(root=root, left=left, right=_index(right_dir) if right_dir.is_dir() else {})

    def keys(self, pairs: Sequence[StereoPair]) -> dict[str, str]:
        """pair_id → the stem its maps go by: the pair id, else a left image stem no other pair shares.

        A pair with neither is one error naming the files the folder would need."""
        stems = Counter(pair.left.stem for pair in pairs)
        keys: dict[str, str] = {}
        for pair in pairs:
            if pair.pair_id in self.left:
                keys[pair.pair_id] = pair.pair_id
            elif stems[pair.left.stem] == 1 and pair.left.stem in self.left:
                keys[pair.pair_id] = pair.left.stem
            else:
                shared = "" if stems[pair.left.stem] == 1 else f" (its left image's stem {pair.left.stem!r} is" \
                    " shared by other pairs, so only the id can name it)"
                names = " or ".join(f"{stem}.{{pfm,png,npy}}" for stem in
                                    dict.fromkeys([pair.pair_id] + ([pair.left.stem] if not shared else [])))
                raise InputFileError(f"{self.root}: no teacher map for pair {pair.pair_id} ({pair.left}):"
                                     f" expected {names}{shared}")
        return keys

    def view(self, pair: StereoPair, key: str, tests: TeacherParams) -> TeacherView:
        """The pair's teacher maps, checked against its size; its right-view map too when ``tests`` has
        a left-right check."""
        disparity = _read_map(self.left[key], pair)
        if tests.lrc_px is None:
            return TeacherView(disparity=disparity, discrepancy=None, tests=tests)
        if key not in self.right:
            raise InputFileError(f"{self.root / RIGHT_FOLDER}: no right-view teacher map for pair {pair.pair_id}:"
                                 f" expected {key}.{{pfm,png,npy}} (the teacher's left-right check needs one"
                                 " per pair; set teacher.lrc_px null to go without)")
        right = _read_map(self.right[key], pair)
        return TeacherView(disparity=disparity, discrepancy=lrc_discrepancy(disparity, right), tests=tests)


def _read_map(path: Path, pair: StereoPair) -> np.ndarray:
    """One map as float32 (0 = no label), its size checked against the pair's images."""
    disparity = read_disparity(path)
    if disparity.shape != (pair.height, pair.width):
        raise InputFileError(f"{path}: teacher map is {disparity.shape[0]}x{disparity.shape[1]} but pair"
                             f" {pair.pair_id}'s images are {pair.height}x{pair.width} (maps are at the"
                             " images' own resolution)")
    return disparity
