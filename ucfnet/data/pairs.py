"""The stereo pair record every stage passes around, and how one is built from files."""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path

from ucfnet.data.formats import image_size
from ucfnet.errors import InputFileError

#: hex characters of the SHA-256 content hash kept as the pair id
PAIR_ID_LENGTH = 16

SOURCE_DOMAIN = "source"
TARGET_DOMAIN = "target"


@dataclass(frozen=True)
class StereoPair:
    """One rectified stereo pair on disk.

    ``pair_id`` is a content hash of the two image files, so it survives renames and moves and
    names the same pair in every stage's outputs. ``disparity`` is the left-view ground truth
    (``None`` when the dataset has none), ``calib`` a Middlebury ``calib.txt`` when known.
    ``scale`` is the factor the network sees the images resized by (its spec's ``?scale=``; not
    stored in manifests: the spec in params says it).
    """

    pair_id: str
    dataset: str
    domain: str
    split: str
    left: Path
    right: Path
    disparity: Path | None
    calib: Path | None
    height: int
    width: int
    scale: float = 1.0

    @property
    def has_gt(self) -> bool:
        return self.disparity is not None


def pair_id_for(left: Path, right: Path) -> str:
    """Content hash of the left and right image bytes (first :data:`PAIR_ID_LENGTH` hex chars)."""
    digest = hashlib.sha256()
    for path in (left, right):
        data = Path(path).read_bytes()
        # Length-prefix each file so (ab, c) and (a, bc) can never hash alike.
        digest.update(len(data).to_bytes(8, "little"))
        digest.update(data)
    return digest.hexdigest()[:PAIR_ID_LENGTH]


def make_pair(
    left: Path, right: Path, *, dataset: str, domain: str, split: str,
    disparity: Path | None = None, calib: Path | None = None,
) -> StereoPair:
    """Build a :class:`StereoPair`, checking that both images decode and have the same size.

    Raises :class:`InputFileError` naming the offending file.
    """
    left, right = Path(left), Path(right)
    left_hw, right_hw = image_size(left), image_size(right)
    if left_hw != right_hw:
        raise InputFileError(
            f"{right}: size {right_hw[0]}x{right_hw[1]} differs from the left image {left}"
            f" ({left_hw[0]}x{left_hw[1]}); a stereo pair needs equal sizes"
        )
    for path, what in ((disparity, "ground-truth disparity"), (calib, "calib.txt")):
        if path is not None and not Path(path).is_file():
            raise InputFileError(f"{path}: file not found (expected the {what} of {left})")
    return StereoPair(
        pair_id=pair_id_for(left, right), dataset=dataset, domain=domain, split=split,
        left=left, right=right, disparity=None if disparity is None else Path(disparity),
        calib=None if calib is None else Path(calib), height=left_hw[0], width=left_hw[1],
    )


def nonoccluded_mask_path(pair: StereoPair) -> Path | None:
    """The Middlebury-layout ``mask0nocc.png`` beside a pair's left image, when it exists."""
    path = pair.left.parent / "mask0nocc.png"
    return path if path.is_file() else None
