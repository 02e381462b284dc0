"""Run a checkpoint over stereo pairs: dense disparity, pixel-level σ and area-level uncertainty.

The prediction store of one round is a folder::

    <out_dir>/<pair_id>.npz        disparity float32, sigma float16, area float16 (with an area net)
    <out_dir>/predictions.parquet  one row a pair (PREDICTION_SCHEMA)

written as a whole through :func:`ucfnet.io.atomic.atomic_directory`, so a killed run leaves the
previous store intact.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pandas as pd
import torch
from tqdm import tqdm

from ucfnet.colorize import colorize_disparity, write_png
from ucfnet.data.formats import read_image, write_pfm
from ucfnet.data.pairs import StereoPair
from ucfnet.errors import CheckpointError, InputFileError
from ucfnet.inference.store import (
    PREDICTION_SCHEMA,
    PREDICTIONS_TABLE,
    PathLike,
    Prediction,
    file_stem,
    save_prediction,
)
from ucfnet.io.atomic import atomic_directory
from ucfnet.io.checkpoints import Checkpoint, load_checkpoint
from ucfnet.io.tables import write_rows
from ucfnet.runtime.devices import resolve_device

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
) -> Prediction:
    """Predict disparity, σ and (when the checkpoint has an area net) the area-level uncertainty.

    ``left``/``right`` are float32 H×W×3 RGB in [0, 1]; ``names`` label them in error messages.
    """
    if checkpoint.stereo is None:
        raise CheckpointError(f"checkpoint {checkpoint.path}: it holds no stereo network to predict with")
    left, right = np.asarray(left, dtype=np.float32), np.asarray(right, dtype=np.float32)
    _check_images(left, right, *names)
    device = _as_device(device)
    stereo, area_net = checkpoint.stereo, checkpoint.area
    networks = [net for net in (stereo, area_net) if net is not None]
    # Callers may be mid-training (validation during adaptation): restore their modes afterwards.
    modes = [net.training for net in networks]
    try:
        for net in networks:
            net.to(device).eval()
        with torch.inference_mode():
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

    return Prediction(disparity=host(disparity), sigma=host(sigma), area=None if area is None else host(area))


def predict_pairs(
    checkpoint: Checkpoint,
    pairs: Sequence[StereoPair],
    out_dir: PathLike,
    device: torch.device | str = "cpu",
) -> pd.DataFrame:
    """Predict every pair and write the prediction store ``out_dir`` (replaced as a whole)."""
    device = _as_device(device)
    stems = [file_stem(pair.pair_id) for pair in pairs]
    if len(set(stems)) != len(stems):
        raise InputFileError("pair list holds duplicate pair ids; each pair must appear once")
    rows = []
    with atomic_directory(out_dir) as tmp:
        for pair, stem in zip(tqdm(pairs, desc="predict", unit="pair", disable=None), stems):
            left, right = read_image(pair.left), read_image(pair.right)
            start = time.perf_counter()
            prediction = predict_pair(checkpoint, left, right, device, names=(str(pair.left), str(pair.right)))
            seconds = time.perf_counter() - start
            save_prediction(tmp / f"{stem}.npz", prediction)
            rows.append({
                "pair_id": pair.pair_id, "npz": f"{stem}.npz",
                "height": prediction.shape[0], "width": prediction.shape[1],
                "sigma_mean": float(prediction.sigma.mean()),
                "sigma_median": float(np.median(prediction.sigma)),
                "area_mean": None if prediction.area is None else float(prediction.area.mean()),
                "seconds": seconds,
            })
        table = write_rows(rows, PREDICTION_SCHEMA, tmp / PREDICTIONS_TABLE)
    return table.to_pandas()


def infer_to_directory(
    checkpoint_path: PathLike,
    left_path: PathLike,
    right_path: PathLike,
    out_dir: PathLike,
    device: torch.device | str = "auto",
) -> dict[str, Path]:
    """`ucfnet infer`: write disparity.pfm, uncertainty_pixel.pfm, uncertainty_area.pfm (with an
    area net) and disparity.png into ``out_dir`` at input resolution; returns the written paths.

    Each file is replaced atomically; other files already in ``out_dir`` are left alone.
    """
    device = _as_device(device)
    left_path, right_path, out_dir = Path(left_path), Path(right_path), Path(out_dir)
    left, right = read_image(left_path), read_image(right_path)
    checkpoint = load_checkpoint(checkpoint_path, device)
    prediction = predict_pair(checkpoint, left, right, device, names=(str(left_path), str(right_path)))
    out_dir.mkdir(parents=True, exist_ok=True)
    written = {
        "disparity": out_dir / "disparity.pfm",
        "uncertainty_pixel": out_dir / "uncertainty_pixel.pfm",
        "disparity_png": out_dir / "disparity.png",
    }
    write_pfm(written["disparity"], prediction.disparity)
    write_pfm(written["uncertainty_pixel"], prediction.sigma)
    area_path = out_dir / "uncertainty_area.pfm"
    if prediction.area is not None:
        written["uncertainty_area"] = area_path
        write_pfm(area_path, prediction.area)
    elif area_path.exists():
        # A map left by an earlier checkpoint would pass for this one's.
        area_path.unlink()
    write_png(written["disparity_png"], colorize_disparity(prediction.disparity))
    return written

