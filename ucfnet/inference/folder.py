"""`ucfnet infer --dataset SPEC --out DIR`: the single-pair infer set for every pair of a dataset.

Contract:

* ``SPEC`` is any dataset spec :mod:`ucfnet.data.specs` resolves (``pairs:DIR``,
  ``middlebury:DIR``, ``kitti2015:DIR``, …, the built-ins). Ground truth is not read.
* Each pair gets one sub-folder ``DIR/<pair_id>/`` (the pair id, a content hash of its images,
  made file-name safe) holding what ``ucfnet infer LEFT RIGHT`` writes:
  ``disparity.pfm``, ``uncertainty_pixel.pfm``, ``uncertainty_area.pfm`` (with an area net),
  ``disparity.png`` and that pair's ``infer.json``, all at the input resolution. Each set is
  written by :func:`ucfnet.inference.predictor.infer_to_directory`, staged and moved in with its
  record last, so a killed run leaves every pair folder either complete or without a record.
* Resumable: a pair whose folder already holds a complete set (its ``infer.json`` present, every
  file it lists present, made by the same checkpoint file (SHA-256) at the same precision, with
  the area map exactly when this checkpoint has an area net, at the same ``?scale=``) is skipped;
  any other is (re)written.
* ``SPEC?scale=S`` (:mod:`ucfnet.data.specs`): the network sees every pair resized by S; the maps
  are still written at each pair's input resolution, disparity and σ divided by S.
* ``DIR/infer.json`` records the run: the checkpoint and its SHA-256, the dataset, the precision,
  pairs written and skipped, seconds and pairs/s, and every pair's folder and images. It is
  written last, atomically.
* Wrong input (an unknown spec, an empty dataset, pair ids that collide once made safe, a dataset
  whose disparities exceed the network's ``max_disp`` at its scale:
  :mod:`ucfnet.data.target_checks`) is one :class:`ucfnet.errors.UCFNetError` naming it,
  raised before any pair is predicted.
"""

from __future__ import annotations

import json
import logging
import re
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import torch
from tqdm import tqdm

from ucfnet.data.pairs import StereoPair
from ucfnet.data.specs import scan_dataset
from ucfnet.data.target_checks import check_disparity_range
from ucfnet.errors import DatasetError
from ucfnet.inference.predictor import INFER_RECORD, infer_to_directory
from ucfnet.inference.store import PathLike
from ucfnet.io.checkpoints import Checkpoint, load_checkpoint
from ucfnet.io.checksums import file_checksum
from ucfnet.io.jsonio import write_json
from ucfnet.runtime.devices import resolve_device
from ucfnet.runtime.precision import precision

log = logging.getLogger(__name__)

AREA_MAP = "uncertainty_area.pfm"

_UNSAFE = re.compile(r"[^A-Za-z0-9._-]")


def pair_folder_name(pair_id: str) -> str:
    """The sub-folder of a pair: its id with every character outside ``[A-Za-z0-9._-]`` made ``_``
    (content-hash ids are unchanged); never hidden, never ``.`` or ``..``."""
    name = _UNSAFE.sub("_", pair_id)
    return name if name and not name.startswith(".") else f"_{name}"


@dataclass
class FolderRun:
    """What one folder run did; ``record`` is the ``DIR/infer.json`` it wrote."""

    out_dir: Path
    written: list[str] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    seconds: float = 0.0
    pairs_per_second: float = 0.0
    record: dict[str, object] = field(default_factory=dict)

    @property
    def record_path(self) -> Path:
        return self.out_dir / INFER_RECORD


def dataset_pairs_for_inference(spec: str, data_root: Path) -> list[StereoPair]:
    """Every pair ``spec`` names (ground truth unread); files a ``pairs:`` scan skipped are logged."""
    result = scan_dataset(spec, data_root, validate_gt=False)
    for rejected in result.rejected:
        log.warning("skipped %s: %s", rejected.path, rejected.reason)
    if not result.pairs:  # scan_dataset refuses empty folders; a built-in may still hold none
        raise DatasetError(f"dataset {spec!r}: no pairs to infer")
    return result.pairs


def _folders(pairs: Sequence[StereoPair], spec: str) -> list[str]:
    names = [pair_folder_name(pair.pair_id) for pair in pairs]
    seen: dict[str, StereoPair] = {}
    for name, pair in zip(names, pairs):
        if name in seen:
            raise DatasetError(f"dataset {spec!r}: pairs {seen[name].left} and {pair.left} would share the"
                               f" output folder {name!r} (expected distinct pair ids)")
        seen[name] = pair
    return names


def is_complete(folder: Path, model_sha256: str, with_area: bool, scale: float = 1.0) -> bool:
    """Whether ``folder`` holds a whole infer set made by this checkpoint at this precision and scale."""
    try:
        record = json.loads((folder / INFER_RECORD).read_text())
    except (OSError, ValueError):
        return False
    if not isinstance(record, dict):
        return False
    files = record.get("files")
    if record.get("model_sha256") != model_sha256 or record.get("precision") != precision() \
            or record.get("scale", 1.0) != scale or not isinstance(files, list) or (AREA_MAP in files) != with_area:
        return False
    return all(isinstance(name, str) and (folder / name).is_file() for name in files)


def infer_folder(
    checkpoint_path: PathLike,
    spec: str,
    out_dir: PathLike,
    data_root: Path = Path("data"),
    device: torch.device | str = "auto",
    *,
    checkpoint: Checkpoint | None = None,
    check_range: bool = True,
) -> FolderRun:
    """Write the infer set of every pair of ``spec`` into ``out_dir/<pair folder>/`` (see the module
    docstring), skipping complete ones; returns what was done. ``checkpoint``: already loaded;
    ``check_range=False`` predicts even a dataset whose disparities exceed the network's range."""
    started = time.perf_counter()
    checkpoint_path, out_dir = Path(checkpoint_path), Path(out_dir)
    pairs = dataset_pairs_for_inference(spec, Path(data_root))
    folders = _folders(pairs, spec)
    device = resolve_device(device) if isinstance(device, str) else device
    if checkpoint is None:
        checkpoint = load_checkpoint(checkpoint_path, device)
    if check_range:
        check_disparity_range(spec, pairs, float(checkpoint.stereo.config["max_disp"]))
    model_sha256 = file_checksum(checkpoint_path)
    with_area = checkpoint.area is not None
    run = FolderRun(out_dir=out_dir)
    entries: list[dict[str, object]] = []
    inferring = 0.0
    out_dir.mkdir(parents=True, exist_ok=True)
    progress = tqdm(list(zip(pairs, folders)), desc="infer", unit="pair", disable=None)
    for pair, name in progress:
        folder = out_dir / name
        if is_complete(folder, model_sha256, with_area, pair.scale):
            run.skipped.append(pair.pair_id)
            status = "skipped"
        else:
            pair_start = time.perf_counter()
            infer_to_directory(checkpoint_path, pair.left, pair.right, folder, device, checkpoint=checkpoint,
                               model_sha256=model_sha256, record={"pair_id": pair.pair_id, "dataset": spec},
                               scale=pair.scale)
            inferring += time.perf_counter() - pair_start
            run.written.append(pair.pair_id)
            status = "written"
        progress.set_postfix(written=len(run.written), skipped=len(run.skipped), refresh=False)
        entries.append({"pair_id": pair.pair_id, "folder": name, "left": str(pair.left),
                        "right": str(pair.right), "status": status})
    run.seconds = time.perf_counter() - started
    run.pairs_per_second = len(run.written) / inferring if inferring > 0 else 0.0
    run.record = {
        "checkpoint": str(checkpoint_path), "model_sha256": model_sha256, "dataset": spec,
        "precision": precision(), "device": str(device),
        "pairs": len(pairs), "pairs_written": len(run.written), "pairs_skipped": len(run.skipped),
        # the whole run (scan, checkpoint load, every pair); pairs/s over the written pairs' own time
        "seconds": round(run.seconds, 3), "seconds_inferring": round(inferring, 3),
        "pairs_per_second": round(run.pairs_per_second, 4),
        "files_per_pair": sorted(["disparity.pfm", "uncertainty_pixel.pfm", "disparity.png", INFER_RECORD]
                                 + ([AREA_MAP] if with_area else [])),
        "pair_folders": entries,
    }
    write_json(run.record_path, run.record)
    return run
