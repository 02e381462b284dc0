"""Dataset spec strings (``kind:DIR`` or a built-in name) → lists of :class:`StereoPair`.

Layouts:

* ``sceneflow:DIR`` — FlyingThings3D / Driving / Monkaa: ``frames_finalpass`` (or
  ``frames_cleanpass``) ``/…/left|right/*.png`` with ``disparity/…/left/*.pfm``; DIR may also be a
  folder holding several such datasets.
* ``kitti2015:DIR`` — ``training/image_2``, ``image_3``, ``disp_occ_0`` (frames ``*_10.png``).
* ``kitti2012:DIR`` — ``training/colored_0``, ``colored_1``, ``disp_occ``.
* ``middlebury:DIR`` / ``eth3d:DIR`` — one folder a scene: ``im0.png im1.png [disp0GT.pfm]
  [calib.txt]``.
* ``pairs:DIR`` — unlabelled ``DIR/left`` and ``DIR/right`` matched by file name; unreadable or
  mismatched files are skipped and recorded as rejected instead of failing the scan.
* built-ins ``synthetic-source``, ``synthetic-target``, ``synthetic-holdout``, ``middlebury-motorcycle`` — folders under
  ``data_root`` in the Middlebury layout, written by the prepare stage.

A relative DIR is taken relative to the current working directory (the repository root when a
DVC stage runs).

Options follow the spec after ``?``, ``&``-separated (``pairs:DIR?scale=0.5``,
``middlebury-motorcycle?scale=0.5&unrectified=keep``); they say how the pipeline treats the pairs,
not which pairs there are, so a spec's manifest and name ignore them:

* ``scale=S`` (0 < S ≤ 1, default 1) — the network sees the dataset's images resized by S:
  disparities are predicted at that size and written back at the input resolution (divided by S),
  so a camera whose disparities exceed ``model.max_disp`` fits (``docs/own-camera.md``).
* ``unrectified=keep`` (default ``reject``) — train on pairs the rectification check flags
  (:mod:`ucfnet.data.rectification`) instead of leaving them out.

The options are parsed by :mod:`ucfnet.spec_options` (which params validation uses too).
"""

from __future__ import annotations

import logging
import os
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path

from tqdm import tqdm

from ucfnet.data.formats import read_disparity
from ucfnet.data.manifest import RejectedFile, reject, write_rejected
from ucfnet.data.pairs import SOURCE_DOMAIN, TARGET_DOMAIN, StereoPair, make_pair
from ucfnet.errors import DatasetError, InputFileError
from ucfnet.spec_options import split_options

log = logging.getLogger(__name__)

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".ppm", ".bmp", ".tif", ".tiff")

#: built-in name → (folder under data_root, domain)
BUILTIN_DATASETS = {
    "synthetic-source": (Path("synthetic") / "source", SOURCE_DOMAIN),
    "synthetic-target": (Path("synthetic") / "target", TARGET_DOMAIN),
    "synthetic-holdout": (Path("synthetic") / "holdout", TARGET_DOMAIN),
    "middlebury-motorcycle": (Path("middlebury-motorcycle"), TARGET_DOMAIN),
}

LAYOUTS = {
    "sceneflow": "frames_finalpass|frames_cleanpass/…/left|right/*.png and disparity/…/left/*.pfm",
    "kitti2015": "training/image_2, training/image_3 and training/disp_occ_0 with *_10.png",
    "kitti2012": "training/colored_0, training/colored_1 and training/disp_occ with *_10.png",
    "middlebury": "one folder a scene holding im0.png, im1.png [disp0GT.pfm] [calib.txt]",
    "eth3d": "one folder a scene holding im0.png, im1.png [disp0GT.pfm] [calib.txt]",
    "pairs": "left/ and right/ folders of images matched by file name",
}

KNOWN_KINDS = (*LAYOUTS, *BUILTIN_DATASETS)

def with_options(pairs: list[StereoPair], spec: str) -> list[StereoPair]:
    """``pairs`` carrying the scale ``spec``'s options give (unchanged when it is 1); ``scale=auto``,
    which only the pipeline resolves (:func:`ucfnet.runtime.datasets.dataset_pairs`), is refused."""
    base, options = split_options(spec)
    if options.scale is None:
        raise DatasetError(f"dataset spec {spec!r}: scale=auto is chosen by the pipeline's target_manifests stage"
                           f" (params.yaml's targets); here give a number, e.g. {base}?scale=0.5")
    return with_scale(pairs, options.scale)


def with_scale(pairs: list[StereoPair], scale: float) -> list[StereoPair]:
    """``pairs`` seen at ``scale`` (unchanged when it is 1)."""
    return pairs if scale == 1.0 else [replace(pair, scale=scale) for pair in pairs]


@dataclass
class ScanResult:
    """Pairs found by a scan and, for unlabelled input, the files it skipped."""

    pairs: list[StereoPair]
    rejected: list[RejectedFile] = field(default_factory=list)


def parse_spec(spec: str) -> tuple[str, Path | None]:
    """Split ``kind:DIR`` (or a built-in name, either with options) into (kind, folder or None)."""
    spec = split_options(spec)[0]
    if spec in BUILTIN_DATASETS:
        return spec, None
    kind, sep, folder = spec.partition(":")
    if not sep or kind not in LAYOUTS or not folder:
        raise DatasetError(
            f"dataset spec {spec!r}: expected KIND:DIR with KIND one of {', '.join(LAYOUTS)},"
            f" or a built-in name ({', '.join(BUILTIN_DATASETS)})"
        )
    return kind, Path(folder).expanduser()


#: The manifest groups, one DVC stage each: ``source`` (what pre-training and the area net read)
#: and ``targets`` (adaptation targets, evaluation, mono), so new target pairs never make the
#: source-domain stages stale.
MANIFEST_GROUPS = ("source", "targets")


def manifest_path(name: str, data_root: Path, group: str) -> Path:
    """Where the manifests stages keep a dataset's manifest: ``data_root/manifests/GROUP/NAME.parquet``."""
    return _group_dir(data_root, group) / f"{name}.parquet"


def _group_dir(data_root: Path, group: str) -> Path:
    if group not in MANIFEST_GROUPS:
        raise ValueError(f"manifest group {group!r}: expected one of {MANIFEST_GROUPS}")
    return Path(data_root) / "manifests" / group


def builtin_dir(name: str, data_root: Path) -> Path:
    """Folder of a built-in dataset under ``data_root``."""
    return Path(data_root) / BUILTIN_DATASETS[name][0]


def rejected_path(name: str, data_root: Path, group: str) -> Path:
    """Where the rejected-files table of a scanned dataset goes, beside its manifest."""
    return _group_dir(data_root, group) / f"{name}.rejected.parquet"


def resolve_dataset(spec: str, data_root: Path, rejected_table: Path | None = None,
                    allow_empty: bool = False) -> list[StereoPair]:
    """All pairs a spec names (see the module docstring).

    Files skipped while scanning unlabelled input are logged and, with ``rejected_table``, written
    to that Parquet table (always written then, empty when nothing was skipped). ``allow_empty``:
    see :func:`scan_dataset`.
    """
    result = scan_dataset(spec, data_root, allow_empty=allow_empty)
    for rejected in result.rejected:
        log.warning("skipped %s: %s", rejected.path, rejected.reason)
    if rejected_table is not None:
        write_rejected(result.rejected, rejected_table)
    return result.pairs


def scan_dataset(spec: str, data_root: Path, validate_gt: bool = True, allow_empty: bool = False) -> ScanResult:
    """Scan the folder a spec names; ``validate_gt`` also reads every ground truth once.

    Raises :class:`DatasetError` for an unknown kind, a missing or empty folder or a wrong layout,
    and :class:`InputFileError` naming the file for a bad file in a labelled layout. With
    ``allow_empty``, a ``pairs:`` folder that holds no image yet (a drop folder such as
    ``data/ingested`` before its first ingest) is a dataset of no pairs instead. The pairs carry the
    spec's scale (:func:`with_options`).
    """
    result = _scan(spec, data_root, validate_gt, allow_empty)
    return ScanResult(with_options(result.pairs, spec), result.rejected)


def _scan(spec: str, data_root: Path, validate_gt: bool, allow_empty: bool = False) -> ScanResult:
    kind, folder = parse_spec(spec)
    if folder is None:
        # Built-ins are always scanned from their folders, never from a manifest: a persisted
        # manifest may be stale or re-split by a later stage.
        return ScanResult(scan_builtin_folder(kind, Path(data_root), validate_gt))
    if not folder.is_dir():
        raise DatasetError(f"dataset {spec!r}: folder {folder} not found (expected {LAYOUTS[kind]})")
    if allow_empty and kind == "pairs" and not _holds_images(folder):
        log.warning("dataset %r: %s holds no pairs yet; a target with no pairs", spec, folder)
        return ScanResult([])
    if not any(folder.iterdir()):
        raise DatasetError(f"dataset {spec!r}: folder {folder} is empty (expected {LAYOUTS[kind]})")
    if kind == "pairs":
        result = _scan_unlabelled(folder)
    else:
        scanner: Callable[[Path, str], list[StereoPair]] = {
            "sceneflow": _scan_sceneflow, "kitti2015": _scan_kitti2015, "kitti2012": _scan_kitti2012,
            "middlebury": _scan_scenes, "eth3d": _scan_scenes,
        }[kind]
        result = ScanResult(scanner(folder, kind))
    if not result.pairs:
        raise DatasetError(
            f"dataset {spec!r}: no usable pairs in {folder} (expected {LAYOUTS[kind]})"
            + (f"; {len(result.rejected)} file(s) rejected" if result.rejected else "")
        )
    if kind != "pairs":
        _check_unique(result.pairs, spec)
        if validate_gt:
            _validate_ground_truth(result.pairs)
    return result


def _check_unique(pairs: list[StereoPair], spec: str) -> None:
    seen: dict[str, StereoPair] = {}
    for pair in pairs:
        if pair.pair_id in seen:
            raise DatasetError(
                f"dataset {spec!r}: {pair.left} and {seen[pair.pair_id].left} hold identical image"
                " pairs (expected each pair once)"
            )
        seen[pair.pair_id] = pair


def _validate_ground_truth(pairs: list[StereoPair]) -> None:
    labelled = [p for p in pairs if p.disparity is not None]
    for pair in tqdm(labelled, desc="checking ground truth", disable=None, leave=False):
        disparity = read_disparity(pair.disparity)
        if disparity.shape != (pair.height, pair.width):
            raise InputFileError(
                f"{pair.disparity}: disparity is {disparity.shape[0]}x{disparity.shape[1]} but the"
                f" images are {pair.height}x{pair.width} (expected equal sizes)"
            )


def scan_builtin_folder(name: str, data_root: Path, validate_gt: bool = True) -> list[StereoPair]:
    """Scan a built-in dataset's folder itself (ignoring any manifest); the prepare step uses this."""
    folder = builtin_dir(name, data_root)
    if not folder.is_dir():
        raise DatasetError(
            f"built-in dataset {name!r} is not prepared: {folder} not found. Run the prepare stage"
            " first (`dvc repro prepare`)"
        )
    pairs = _scan_scenes(folder, name, require_gt=True)
    _check_unique(pairs, name)
    if validate_gt:
        _validate_ground_truth(pairs)
    return pairs


def _domain(kind: str) -> str:
    if kind in BUILTIN_DATASETS:
        return BUILTIN_DATASETS[kind][1]
    return SOURCE_DOMAIN if kind == "sceneflow" else TARGET_DOMAIN


def _scan_scenes(folder: Path, kind: str, require_gt: bool = False) -> list[StereoPair]:
    """Middlebury / ETH3D: one sub-folder a scene with im0.png and im1.png."""
    scenes = sorted(d for d in folder.iterdir() if d.is_dir() and not d.name.startswith("."))
    pairs = []
    for scene in tqdm(scenes, desc=f"scanning {kind}", disable=None, leave=False):
        left, right = scene / "im0.png", scene / "im1.png"
        if not left.is_file() and not right.is_file():
            continue  # not a scene (e.g. a stray folder); an empty result is reported below
        if not left.is_file() or not right.is_file():
            missing = left if not left.is_file() else right
            raise InputFileError(f"{missing}: file not found (expected im0.png and im1.png in {scene})")
        disparity = scene / "disp0GT.pfm"
        if require_gt and not disparity.is_file():
            raise InputFileError(f"{disparity}: file not found (the {kind} layout promises ground truth)")
        calib = scene / "calib.txt"
        pairs.append(make_pair(
            left, right, dataset=kind, domain=_domain(kind), split="train",
            disparity=disparity if disparity.is_file() else None,
            calib=calib if calib.is_file() else None,
        ))
    if not pairs:
        raise DatasetError(f"{kind} dataset {folder}: no scene folders found (expected {LAYOUTS['middlebury']})")
    return pairs


def _training_dir(folder: Path, required: tuple[str, ...], kind: str) -> Path:
    for candidate in (folder / "training", folder):
        if all((candidate / name).is_dir() for name in required):
            return candidate
    raise DatasetError(f"{kind} dataset {folder}: wrong layout (expected {LAYOUTS[kind]})")


def _scan_kitti(folder: Path, kind: str, left_dir: str, right_dir: str, disp_dir: str) -> list[StereoPair]:
    training = _training_dir(folder, (left_dir, right_dir, disp_dir), kind)
    lefts = sorted((training / left_dir).glob("*_10.png"))
    pairs = []
    for left in tqdm(lefts, desc=f"scanning {kind}", disable=None, leave=False):
        right, disparity = training / right_dir / left.name, training / disp_dir / left.name
        for path, what in ((right, "right image"), (disparity, "ground-truth disparity")):
            if not path.is_file():
                raise InputFileError(f"{path}: file not found (expected the {what} of {left})")
        pairs.append(make_pair(left, right, dataset=kind, domain=_domain(kind), split="train",
                               disparity=disparity))
    return pairs


def _scan_kitti2015(folder: Path, kind: str) -> list[StereoPair]:
    return _scan_kitti(folder, kind, "image_2", "image_3", "disp_occ_0")


def _scan_kitti2012(folder: Path, kind: str) -> list[StereoPair]:
    return _scan_kitti(folder, kind, "colored_0", "colored_1", "disp_occ")


PASSES = ("frames_finalpass", "frames_cleanpass")


def _scan_sceneflow(folder: Path, kind: str) -> list[StereoPair]:
    def has_pass(d: Path) -> bool:
        return any((d / name).is_dir() for name in PASSES)

    roots = [folder] if has_pass(folder) else sorted(d for d in folder.iterdir() if d.is_dir() and has_pass(d))
    if not roots:
        raise DatasetError(f"{kind} dataset {folder}: wrong layout (expected {LAYOUTS[kind]})")
    pairs = []
    for root in roots:
        frames = next(root / name for name in PASSES if (root / name).is_dir())
        disparity_root = root / "disparity"
        if not disparity_root.is_dir():
            raise DatasetError(f"{kind} dataset {root}: no disparity/ folder (expected {LAYOUTS[kind]})")
        lefts = sorted(p for p in frames.rglob("*.png") if p.parent.name == "left")
        for left in tqdm(lefts, desc=f"scanning {root.name}", disable=None, leave=False):
            relative = left.relative_to(frames)
            right = frames / relative.parent.parent / "right" / relative.name
            disparity = disparity_root / relative.with_suffix(".pfm")
            for path, what in ((right, "right image"), (disparity, "ground-truth disparity")):
                if not path.is_file():
                    raise InputFileError(f"{path}: file not found (expected the {what} of {left})")
            split = "test" if "TEST" in relative.parts else "train"
            pairs.append(make_pair(left, right, dataset=kind, domain=_domain(kind), split=split,
                                   disparity=disparity))
    return pairs


def _holds_images(folder: Path) -> bool:
    """Whether a ``pairs:`` folder holds an image file, in it or in its left/ or right/."""
    return any(_images_by_name(d) for d in (folder, folder / "left", folder / "right") if d.is_dir())


def _images_by_name(folder: Path) -> dict[str, Path]:
    return {p.name: p for p in sorted(folder.iterdir())
            if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES}


def _scan_unlabelled(folder: Path) -> ScanResult:
    left_dir, right_dir = folder / "left", folder / "right"
    if not left_dir.is_dir() or not right_dir.is_dir():
        raise DatasetError(f"pairs dataset {folder}: wrong layout (expected {LAYOUTS['pairs']})")
    lefts, rights = _images_by_name(left_dir), _images_by_name(right_dir)
    rejected = [reject(rights[name], "no left image of the same name") for name in sorted(set(rights) - set(lefts))]
    pairs, seen = [], set()
    for name, left in tqdm(sorted(lefts.items()), desc="scanning pairs", disable=None, leave=False):
        if name not in rights:
            rejected.append(reject(left, "no right image of the same name"))
            continue
        try:
            pair = make_pair(left, rights[name], dataset="pairs", domain=TARGET_DOMAIN, split="unlabelled")
        except InputFileError as error:
            rejected.append(reject(left, str(error)))
            continue
        if pair.pair_id in seen:
            rejected.append(reject(left, "duplicate of an earlier pair (same image content)"))
            continue
        seen.add(pair.pair_id)
        pairs.append(pair)
    return ScanResult(pairs, rejected)


def spec_name(spec: str) -> str:
    """A file-name-safe name for a spec (built-ins keep their name; ``kind:DIR`` → ``kind-DIRNAME``;
    options are not part of it)."""
    kind, folder = parse_spec(spec)
    if folder is None:
        return kind
    return f"{kind}-{os.path.basename(os.path.normpath(folder))}"
