"""Readers and writers for the file formats stereo datasets use.

* PFM (SceneFlow, Middlebury, ETH3D): either byte order, 1 or 3 channels, rows stored bottom-up,
  ``inf`` marks invalid pixels.
* KITTI disparity PNG: uint16, disparity × 256, 0 = invalid.
* Middlebury ``calib.txt``: ``cam0=[f 0 cx; 0 f cy; 0 0 1]``, ``doffs``, ``baseline`` (mm), ...
* Images: 8- or 16-bit, grayscale, colour or with alpha → float32 H×W×3 RGB in [0, 1].

Every failure raises :class:`ucfnet.errors.InputFileError` naming the file and what was expected.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from ucfnet.errors import InputFileError
from ucfnet.io.atomic import atomic_path, atomic_write_text
from ucfnet.io.pixel_limit import check_pixel_limit

PathLike = str | os.PathLike[str]

#: KITTI stores disparity × 256 in a uint16 PNG
KITTI_SCALE = 256.0


def _require_file(path: Path, what: str) -> None:
    if path.is_dir():
        raise InputFileError(f"{path}: is a directory (expected {what})")
    if not path.is_file():
        raise InputFileError(f"{path}: file not found (expected {what})")


# --------------------------------------------------------------------------------------- PFM


def read_pfm(path: PathLike) -> np.ndarray:
    """Read a PFM file as float32, top row first: H×W for ``Pf``, H×W×3 for ``PF``.

    Values are returned as stored (``inf`` stays ``inf``); :func:`read_disparity` applies the
    invalid-pixel convention.
    """
    path = Path(path)
    _require_file(path, "a PFM file")
    data = path.read_bytes()
    # The header is three whitespace-separated tokens after the magic; a single whitespace byte
    # separates the scale token from the raster.
    match = re.match(rb"(P[Ff])\s+(\d+)\s+(\d+)\s+([-+0-9.eE]+)\s", data)
    if match is None:
        raise InputFileError(
            f"{path}: bad PFM header (expected 'PF' or 'Pf', then width, height and scale)"
        )
    channels = 3 if match.group(1) == b"PF" else 1
    width, height = int(match.group(2)), int(match.group(3))
    try:
        scale = float(match.group(4))
    except ValueError as error:
        raise InputFileError(f"{path}: bad PFM scale {match.group(4)!r} (expected a number)") from error
    if width <= 0 or height <= 0 or scale == 0:
        raise InputFileError(f"{path}: bad PFM header (expected positive size and non-zero scale)")
    dtype = "<f4" if scale < 0 else ">f4"
    count = width * height * channels
    raster = data[match.end():]
    if len(raster) < 4 * count:
        raise InputFileError(
            f"{path}: truncated PFM (expected {4 * count} bytes of {width}x{height}x{channels} floats,"
            f" found {len(raster)})"
        )
    values = np.frombuffer(raster, dtype=dtype, count=count).astype(np.float32)
    shape = (height, width, channels) if channels == 3 else (height, width)
    return np.ascontiguousarray(np.flipud(values.reshape(shape)))


def write_pfm(path: PathLike, array: np.ndarray, little_endian: bool = True) -> None:
    """Write an H×W or H×W×3 array as PFM (atomically), top row first in ``array``."""
    array = np.asarray(array, dtype=np.float32)
    if array.ndim == 2:
        magic = "Pf"
    elif array.ndim == 3 and array.shape[2] == 3:
        magic = "PF"
    else:
        raise ValueError(f"write_pfm expects an HxW or HxWx3 array, got shape {array.shape}")
    height, width = array.shape[:2]
    scale = -1.0 if little_endian else 1.0
    raster = np.flipud(array).astype("<f4" if little_endian else ">f4").tobytes()
    header = f"{magic}\n{width} {height}\n{scale}\n".encode("ascii")
    with atomic_path(path) as tmp:
        tmp.write_bytes(header + raster)


# --------------------------------------------------------------------------------- KITTI PNG


def read_kitti_disparity(path: PathLike) -> np.ndarray:
    """Read a KITTI uint16 disparity PNG as float32 pixels (0 = invalid)."""
    path = Path(path)
    _require_file(path, "a KITTI uint16 disparity PNG")
    check_pixel_limit(path)
    raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if raw is None:
        raise InputFileError(f"{path}: unreadable or corrupt PNG (expected a KITTI uint16 disparity PNG)")
    if raw.dtype != np.uint16 or raw.ndim != 2:
        channels = 1 if raw.ndim == 2 else raw.shape[2]
        raise InputFileError(
            f"{path}: {raw.dtype} image with {channels} channel(s); a KITTI disparity PNG must be"
            " single-channel 16-bit (disparity x 256, 0 = invalid)"
        )
    return raw.astype(np.float32) / KITTI_SCALE


def write_kitti_disparity(path: PathLike, disparity: np.ndarray) -> None:
    """Write disparity as a KITTI uint16 PNG (atomically); non-finite or ≤ 0 pixels become 0."""
    disparity = np.asarray(disparity, dtype=np.float32)
    if disparity.ndim != 2:
        raise ValueError(f"write_kitti_disparity expects an HxW array, got shape {disparity.shape}")
    valid = np.isfinite(disparity) & (disparity > 0)
    scaled = np.where(valid, np.round(np.where(valid, disparity, 0) * KITTI_SCALE), 0)
    # Keep every valid pixel ≥ 1 so a tiny positive disparity is not turned into "invalid".
    scaled = np.where(valid, np.clip(scaled, 1, np.iinfo(np.uint16).max), 0).astype(np.uint16)
    _write_png(path, scaled)


def _write_png(path: PathLike, image: np.ndarray) -> None:
    with atomic_path(path, suffix=".png") as tmp:
        if not cv2.imwrite(str(tmp), image):
            raise OSError(f"could not write PNG {path}")


# ------------------------------------------------------------------------------ calib.txt


@dataclass(frozen=True)
class Calibration:
    """A rectified stereo calibration in the Middlebury ``calib.txt`` sense.

    ``focal`` and ``doffs`` are in pixels, ``baseline`` in the file's units (millimetres for
    Middlebury and the synthetic domains, so ``depth_mm = focal * baseline / (d + doffs)``).
    """

    focal: float
    baseline: float
    doffs: float = 0.0
    width: int | None = None
    height: int | None = None
    ndisp: int | None = None
    vmin: float | None = None
    vmax: float | None = None
    cx: float | None = None
    cy: float | None = None
    baseline_units: str = "mm"

    def depth(self, disparity: np.ndarray) -> np.ndarray:
        """Depth (baseline units) of a disparity map; invalid (≤ 0) disparity gives depth 0."""
        disparity = np.asarray(disparity, dtype=np.float32)
        shifted = disparity + self.doffs
        valid = (disparity > 0) & (shifted > 0)
        return np.where(valid, self.focal * self.baseline / np.where(valid, shifted, 1), 0).astype(
            np.float32
        )


def _parse_matrix(text: str) -> np.ndarray:
    rows = [row.split() for row in text.strip().strip("[]").split(";")]
    return np.array([[float(v) for v in row] for row in rows], dtype=np.float64)


def read_calib(path: PathLike) -> Calibration:
    """Parse a Middlebury/ETH3D ``calib.txt`` into a :class:`Calibration`."""
    path = Path(path)
    _require_file(path, "a Middlebury calib.txt")
    try:
        entries = {}
        for line in path.read_text(encoding="utf-8").splitlines():
            if "=" in line:
                key, value = line.split("=", 1)
                entries[key.strip()] = value.strip()
    except UnicodeDecodeError as error:
        raise InputFileError(f"{path}: not a text file (expected a Middlebury calib.txt)") from error
    if "cam0" not in entries or "baseline" not in entries:
        raise InputFileError(
            f"{path}: missing 'cam0' or 'baseline' (expected a Middlebury calib.txt with"
            " cam0=[f 0 cx; 0 f cy; 0 0 1] and baseline=...)"
        )
    try:
        cam0 = _parse_matrix(entries["cam0"])
        if cam0.shape != (3, 3):
            raise ValueError(f"cam0 has shape {cam0.shape}")

        def number(key: str, kind: type = float) -> float | int | None:
            return kind(float(entries[key])) if key in entries else None

        return Calibration(
            focal=float(cam0[0, 0]), baseline=float(entries["baseline"]),
            doffs=float(number("doffs") or 0.0), width=number("width", int),
            height=number("height", int), ndisp=number("ndisp", int), vmin=number("vmin"),
            vmax=number("vmax"), cx=float(cam0[0, 2]), cy=float(cam0[1, 2]),
        )
    except ValueError as error:
        raise InputFileError(f"{path}: malformed value ({error}); expected a Middlebury calib.txt") from error


def write_calib(path: PathLike, calib: Calibration) -> None:
    """Write ``calib`` as a Middlebury ``calib.txt`` (atomically); both cameras share intrinsics."""
    cx = calib.cx if calib.cx is not None else (calib.width or 0) / 2
    cy = calib.cy if calib.cy is not None else (calib.height or 0) / 2
    lines = []
    for cam, offset in (("cam0", 0.0), ("cam1", calib.doffs)):
        lines.append(f"{cam}=[{calib.focal:.6g} 0 {cx + offset:.6g}; 0 {calib.focal:.6g} {cy:.6g}; 0 0 1]")
    lines += [f"doffs={calib.doffs:.6g}", f"baseline={calib.baseline:.6g}"]
    for key in ("width", "height", "ndisp", "vmin", "vmax"):
        value = getattr(calib, key)
        if value is not None:
            lines.append(f"{key}={value:.6g}" if isinstance(value, float) else f"{key}={value}")
    atomic_write_text(path, "\n".join(lines) + "\n")


# ------------------------------------------------------------------------------------ images


def _decode(path: Path) -> np.ndarray:
    _require_file(path, "an 8- or 16-bit image")
    check_pixel_limit(path)
    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise InputFileError(f"{path}: unreadable or corrupt image (expected an 8- or 16-bit PNG/JPEG)")
    if image.dtype not in (np.uint8, np.uint16):
        raise InputFileError(f"{path}: {image.dtype} pixels (expected an 8- or 16-bit image)")
    if image.ndim == 3 and image.shape[2] not in (1, 3, 4):
        raise InputFileError(f"{path}: {image.shape[2]} channels (expected 1, 3 or 4)")
    return image


def read_image(path: PathLike) -> np.ndarray:
    """Read an image as float32 H×W×3 RGB in [0, 1]; grayscale is replicated, alpha dropped."""
    path = Path(path)
    image = _decode(path)
    scale = 1.0 / np.iinfo(image.dtype).max
    if image.ndim == 2 or image.shape[2] == 1:
        image = cv2.cvtColor(image.reshape(image.shape[:2]), cv2.COLOR_GRAY2RGB)
    elif image.shape[2] == 4:
        image = cv2.cvtColor(image, cv2.COLOR_BGRA2RGB)
    else:
        image = cv2.cvtColor(image, cv2.COLOR_BGR2RGB)
    return image.astype(np.float32) * np.float32(scale)


def image_size(path: PathLike) -> tuple[int, int]:
    """(height, width) of an image, decoding it fully so corrupt files are caught here."""
    image = _decode(Path(path))
    return int(image.shape[0]), int(image.shape[1])


def write_image(path: PathLike, image: np.ndarray) -> None:
    """Write a float RGB [0, 1] H×W×3 (or H×W grayscale) image as an 8-bit PNG, atomically."""
    image = np.asarray(image)
    if image.dtype != np.uint8:
        image = np.round(np.clip(image, 0.0, 1.0) * 255.0).astype(np.uint8)
    if image.ndim == 3:
        image = cv2.cvtColor(image, cv2.COLOR_RGB2BGR)
    _write_png(path, image)


# ---------------------------------------------------------------------------- disparity


def _read_npy_disparity(path: Path) -> np.ndarray:
    """A 2-D float array saved by ``numpy.save`` (never unpickled), as float32."""
    _require_file(path, "a .npy disparity array")
    try:
        array = np.load(path, allow_pickle=False)
    except (ValueError, OSError) as error:
        raise InputFileError(f"{path}: unreadable .npy file ({error}); expected a 2-D float array") from None
    if array.ndim != 2 or not np.issubdtype(array.dtype, np.floating):
        raise InputFileError(f"{path}: {array.dtype} array of shape {array.shape} (expected a 2-D float disparity)")
    return np.ascontiguousarray(array, dtype=np.float32)


def read_disparity(path: PathLike) -> np.ndarray:
    """Read a disparity (``.pfm``, KITTI ``.png`` or a 2-D float ``.npy``) as float32 H×W, invalid = 0.

    ``inf`` (PFM) and 0 (KITTI) mark invalid pixels and become 0, as do negative values; NaN never
    occurs in a valid disparity file, so it is reported as a corrupt file rather than silently masked.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".pfm":
        disparity = read_pfm(path)
        if disparity.ndim == 3:
            raise InputFileError(f"{path}: 3-channel PFM (expected a single-channel 'Pf' disparity)")
    elif suffix == ".png":
        disparity = read_kitti_disparity(path)
    elif suffix == ".npy":
        disparity = _read_npy_disparity(path)
    else:
        raise InputFileError(f"{path}: unknown disparity format {suffix!r} (expected .pfm, .png or .npy)")
    n_nan = int(np.isnan(disparity).sum())
    if n_nan:
        raise InputFileError(
            f"{path}: {n_nan} NaN pixel(s) in a disparity map (expected finite values,"
            " inf or 0 for invalid)"
        )
    disparity[~np.isfinite(disparity) | (disparity < 0)] = 0.0
    return disparity


def read_occlusion_mask(path: PathLike) -> np.ndarray:
    """Read a Middlebury ``mask0nocc.png`` (255 = visible in both views) as a boolean mask."""
    path = Path(path)
    image = _decode(path)
    if image.ndim != 2:
        raise InputFileError(f"{path}: {image.shape[2]} channels (expected a single-channel mask)")
    return image == np.iinfo(image.dtype).max


def write_occlusion_mask(path: PathLike, nonoccluded: np.ndarray, valid: np.ndarray | None = None) -> None:
    """Write a Middlebury-style mask: 255 non-occluded, 128 occluded, 0 invalid (outside ``valid``)."""
    mask = np.where(nonoccluded, 255, 128).astype(np.uint8)
    if valid is not None:
        mask[~valid] = 0
    _write_png(path, mask)

