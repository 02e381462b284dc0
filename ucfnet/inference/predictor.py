"""Run a checkpoint over stereo pairs: dense disparity, pixel-level σ and area-level uncertainty.

The prediction store of one round is a folder::

    <out_dir>/<pair_id>.npz        disparity float32, sigma float16, area float16 (with an area net)
    <out_dir>/predictions.parquet  one row a pair (PREDICTION_SCHEMA)

written as a whole through :func:`ucfnet.io.atomic.atomic_directory`, so a killed run leaves the
previous store intact.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import logging
import os
import shutil
import tempfile
import time
from collections.abc import Iterator, Sequence
from pathlib import Path

import numpy as np
import pandas as pd
import torch
from tqdm import tqdm

from ucfnet.colorize import colorize_disparity, write_png
from ucfnet.data.formats import read_image, write_pfm
from ucfnet.data.pairs import StereoPair
from ucfnet.data.rescale import disparity_to_input, resize_image, resize_map
from ucfnet.errors import CheckpointError, InputFileError
from ucfnet.inference.store import (
    PREDICTION_SCHEMA,
    PREDICTIONS_TABLE,
    PathLike,
    Prediction,
    file_stem,
    reusable_rows,
    save_prediction,
)
from ucfnet.io.atomic import atomic_directory, atomic_write_text
from ucfnet.io.checkpoints import Checkpoint, load_checkpoint
from ucfnet.io.checksums import file_checksum
from ucfnet.io.tables import write_rows
from ucfnet.runtime.devices import resolve_device
from ucfnet.runtime.precision import precision, prediction_autocast

log = logging.getLogger(__name__)

#: in an infer --out folder: the record of the set, moved in last
INFER_RECORD = "infer.json"
#: the staging folder a set is written into inside the --out folder before it is moved in
INFER_STAGING_PREFIX = ".ucfnet-infer."

# Images must be in [0, 1]; a little slack for interpolation overshoot.
_IMAGE_RANGE_SLACK = 1e-3


def _check_images(left: np.ndarray, right: np.ndarray, left_name: str, right_name: str) -> None:
    for image, name in ((left, left_name), (right, right_name)):
        if image.ndim != 3 or image.shape[2] != 3:
            raise InputFileError(f"{name}: shape {image.shape} (expected an HxWx3 RGB image)")
        peak = float(image.max()) if image.size else 0.0
        if peak > 1.0 + _IMAGE_RANGE_SLACK or float(image.min()) < -_IMAGE_RANGE_SLACK:
            raise InputFileError(
                f"{name}: values reach {peak:g} (expected float RGB in [0, 1]; read images with"
                " ucfnet.data.formats.read_image)"
            )
    if left.shape != right.shape:
        raise InputFileError(
            f"{left_name} is {left.shape[0]}x{left.shape[1]} but {right_name} is"
            f" {right.shape[0]}x{right.shape[1]}; a stereo pair needs equal sizes"
        )


def _to_tensor(image: np.ndarray, device: torch.device) -> torch.Tensor:
    return torch.from_numpy(np.ascontiguousarray(image, dtype=np.float32)).permute(2, 0, 1)[None].to(device)


def _as_device(device: torch.device | str) -> torch.device:
    return resolve_device(device) if isinstance(device, str) else device


def predict_pair(
    checkpoint: Checkpoint,
    left: np.ndarray,
    right: np.ndarray,
    device: torch.device | str = "cpu",
    *,
    names: tuple[str, str] = ("left image", "right image"),
    with_area: bool = True,
    scale: float = 1.0,
) -> Prediction:
    """Predict disparity, σ and (when the checkpoint has an area net) the area-level uncertainty.

    ``left``/``right`` are float32 H×W×3 RGB in [0, 1]; ``names`` label them in error messages.
    The arithmetic is the process's prediction precision (:mod:`ucfnet.runtime.precision`).
    ``with_area=False`` skips the area net (``area`` is None) where a caller does not use it.
    ``scale`` (the pair's dataset scale): the network sees the images resized by it; every map is
    returned at the input resolution, disparity and σ divided by it (:mod:`ucfnet.data.rescale`).
    """
    if checkpoint.stereo is None:
        raise CheckpointError(f"checkpoint {checkpoint.path}: it holds no stereo network to predict with")
    left, right = np.asarray(left, dtype=np.float32), np.asarray(right, dtype=np.float32)
    _check_images(left, right, *names)
    if scale != 1.0:
        seen = predict_pair(checkpoint, resize_image(left, scale), resize_image(right, scale), device,
                            names=names, with_area=with_area)
        return _at_input_resolution(seen, left.shape[:2], scale)
    device = _as_device(device)
    stereo, area_net = checkpoint.stereo, checkpoint.area if with_area else None
    networks = [net for net in (stereo, area_net) if net is not None]
    # Callers may be mid-training (validation during adaptation): restore their modes afterwards.
    modes = [net.training for net in networks]
    try:
        for net in networks:
            net.to(device).eval()
        with torch.inference_mode(), prediction_autocast(device):
            left_t, right_t = _to_tensor(left, device), _to_tensor(right, device)
            output = stereo(left_t, right_t)
            disparity, sigma = output["disparity"], output["uncertainty"]
            area = area_net.probability(left_t, disparity, sigma) if area_net is not None else None
    finally:
        for net, mode in zip(networks, modes):
            net.train(mode)
    height, width = left.shape[:2]
    for name, tensor in (("disparity", disparity), ("uncertainty", sigma), ("area", area)):
        if tensor is not None and tuple(tensor.shape[-2:]) != (height, width):
            raise CheckpointError(
                f"checkpoint {checkpoint.path}: the network returned {name} of shape"
                f" {tuple(tensor.shape)} for a {height}x{width} input (expected input resolution)"
            )

    def host(tensor: torch.Tensor) -> np.ndarray:
        return tensor[0].float().cpu().numpy().astype(np.float32)

    return Prediction(disparity=host(disparity), sigma=host(sigma), area=None if area is None else host(area),
                      sigmas={name: host(tensor) for name, tensor in output.get("uncertainties", {}).items()})


def _at_input_resolution(prediction: Prediction, size: tuple[int, int], scale: float) -> Prediction:
    """A prediction made at ``scale`` as maps of the input's ``size``, disparities divided by ``scale``."""
    return Prediction(
        disparity=disparity_to_input(prediction.disparity, size, scale),
        sigma=disparity_to_input(prediction.sigma, size, scale),
        area=None if prediction.area is None else np.clip(resize_map(prediction.area, size), 0.0, 1.0),
        sigmas={name: disparity_to_input(sigma, size, scale) for name, sigma in prediction.sigmas.items()},
    )


def predict_pairs(
    checkpoint: Checkpoint,
    pairs: Sequence[StereoPair],
    out_dir: PathLike,
    device: torch.device | str = "cpu",
    reuse_from: PathLike | None = None,
) -> pd.DataFrame:
    """Predict every pair (each at its ``scale``, stored at its input resolution) and write the
    prediction store ``out_dir`` (replaced as a whole).

    With ``reuse_from`` (an earlier store, often ``out_dir`` itself), a pair that store already
    holds from the same model file (SHA-256) at the same precision and scale is taken from it, not predicted.
    """
    device = _as_device(device)
    stems = [file_stem(pair.pair_id) for pair in pairs]
    if len(set(stems)) != len(stems):
        raise InputFileError("pair list holds duplicate pair ids; each pair must appear once")
    model_sha256 = file_checksum(checkpoint.path) if checkpoint.path is not None else "unsaved"
    earlier = {} if reuse_from is None or checkpoint.path is None else \
        reusable_rows(reuse_from, model_sha256, precision())
    # a pair's scale may change (another ?scale=, or the one ?scale=auto chose for new pairs): reuse only at it
    reusable = {pair.pair_id: earlier[pair.pair_id] for pair in pairs
                if pair.pair_id in earlier and (earlier[pair.pair_id].get("scale") or 1.0) == pair.scale}
    reused = [pair for pair in pairs if pair.pair_id in reusable]
    if reusable:
        log.info("predict: %d of %d pairs reused from %s (same model %s…, %s)", len(reused), len(pairs),
                 reuse_from, model_sha256[:12], precision())
    rows = []
    with atomic_directory(out_dir) as tmp:
        for pair, stem in zip(tqdm(pairs, desc="predict", unit="pair", disable=None), stems):
            if pair.pair_id in reusable:
                row = reusable[pair.pair_id]
                _link_or_copy(Path(reuse_from) / row["npz"], tmp / f"{stem}.npz")
                rows.append({**row, "npz": f"{stem}.npz"})
                continue
            left, right = read_image(pair.left), read_image(pair.right)
            start = time.perf_counter()
            prediction = predict_pair(checkpoint, left, right, device, names=(str(pair.left), str(pair.right)),
                                      scale=pair.scale)
            seconds = time.perf_counter() - start
            save_prediction(tmp / f"{stem}.npz", prediction)
            rows.append({
                "pair_id": pair.pair_id, "npz": f"{stem}.npz",
                "height": prediction.shape[0], "width": prediction.shape[1],
                "sigma_mean": float(prediction.sigma.mean()),
                "sigma_median": float(np.median(prediction.sigma)),
                "area_mean": None if prediction.area is None else float(prediction.area.mean()),
                "seconds": seconds, "model_sha256": model_sha256, "precision": precision(), "scale": pair.scale,
            })
        table = write_rows(rows, PREDICTION_SCHEMA, tmp / PREDICTIONS_TABLE)
    return table.to_pandas()


def _link_or_copy(source: Path, target: Path) -> None:
    """A reused prediction: a hard link into the new store (the old one is removed after), else a copy."""
    try:
        os.link(source, target)
    except OSError:
        shutil.copy2(source, target)


def infer_to_directory(
    checkpoint_path: PathLike,
    left_path: PathLike,
    right_path: PathLike,
    out_dir: PathLike,
    device: torch.device | str = "auto",
    *,
    checkpoint: Checkpoint | None = None,
    model_sha256: str | None = None,
    record: dict[str, object] | None = None,
    scale: float = 1.0,
) -> dict[str, Path]:
    """`ucfnet infer`: write disparity.pfm, uncertainty_pixel.pfm, uncertainty_area.pfm (with an
    area net), disparity.png and the record infer.json into ``out_dir`` at input resolution;
    returns the written paths.

    ``checkpoint`` and ``model_sha256``: the network already loaded from ``checkpoint_path`` and
    that file's SHA-256, so a run over many pairs loads and hashes it once
    (:mod:`ucfnet.inference.folder`); ``record``: extra fields for infer.json. ``scale``: the
    network sees the pair resized by it; the maps are still written at the input resolution
    (disparity and σ divided by it), and infer.json records it when it is not 1.

    The whole set is written into a staging folder inside ``out_dir`` first, so a write that fails
    (a full disk, say) is one :class:`InputFileError` and leaves the previous set as it was. Only
    then is it moved in, by renames that need no space: the old record first out, the new one last,
    so ``infer.json`` names the set beside it whenever it exists. Runs into one folder take turns
    (a lock on the folder itself, no lock file); other files in ``out_dir`` are left alone.
    """
    device = _as_device(device)
    left_path, right_path, out_dir = Path(left_path), Path(right_path), Path(out_dir)
    left, right = read_image(left_path), read_image(right_path)
    if checkpoint is None:
        checkpoint = load_checkpoint(checkpoint_path, device)
    prediction = predict_pair(checkpoint, left, right, device, names=(str(left_path), str(right_path)),
                              scale=scale)
    record = {**(record or {}), "left": str(left_path), "right": str(right_path),
              "checkpoint": str(checkpoint_path),
              "model_sha256": model_sha256 or file_checksum(checkpoint_path), "precision": precision(),
              **({"scale": scale} if scale != 1.0 else {})}
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
        with _folder_lock(out_dir):
            names = _write_set(out_dir, prediction, record)
    except OSError as error:
        raise InputFileError(f"--out {out_dir}: cannot write the maps there ({error.strerror or error});"
                             " any earlier set there is unchanged") from error
    return {key: out_dir / name for key, name in names.items()}


@contextlib.contextmanager
def _folder_lock(folder: Path) -> Iterator[None]:
    """Hold an exclusive lock on ``folder`` itself (released by the OS if the process dies)."""
    fd = os.open(folder, os.O_RDONLY | os.O_DIRECTORY)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)


def _write_set(out_dir: Path, prediction: Prediction, record: dict[str, object]) -> dict[str, str]:
    """Write the maps and the record into a staging folder in ``out_dir``, then move them in."""
    names = {"disparity": "disparity.pfm", "uncertainty_pixel": "uncertainty_pixel.pfm",
             "disparity_png": "disparity.png"}
    if prediction.area is not None:
        names["uncertainty_area"] = "uncertainty_area.pfm"
    staging = Path(tempfile.mkdtemp(prefix=INFER_STAGING_PREFIX, dir=out_dir))
    try:
        write_pfm(staging / names["disparity"], prediction.disparity)
        write_pfm(staging / names["uncertainty_pixel"], prediction.sigma)
        if prediction.area is not None:
            write_pfm(staging / names["uncertainty_area"], prediction.area)
        write_png(staging / names["disparity_png"], colorize_disparity(prediction.disparity))
        atomic_write_text(staging / INFER_RECORD,
                          json.dumps({**record, "files": sorted(names.values())}, indent=2) + "\n")
        (out_dir / INFER_RECORD).unlink(missing_ok=True)  # no record vouches for a set being swapped
        for name in names.values():
            os.replace(staging / name, out_dir / name)
        if prediction.area is None:
            # A map left by an earlier checkpoint would pass for this one's.
            (out_dir / "uncertainty_area.pfm").unlink(missing_ok=True)
        os.replace(staging / INFER_RECORD, out_dir / INFER_RECORD)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return {**names, "record": INFER_RECORD}
