"""``ucfnet export --format onnx``: a checkpoint as an ONNX graph of disparity, σ and optionally U_area.

The graph is traced from the reference build (stock PyTorch ops, ``use_kernels("reference")``):
the fast CPU kernels call ``torch.mkldnn_convolution`` and other internals that have no ONNX
symbolic. It is exported with ``torch.onnx.export(dynamo=True)`` at opset :data:`OPSET`, for one
fixed input size (``height`` × ``width``; the network pads to a multiple of 32 inside, so any size
works). Inputs ``left`` and ``right`` are float32 (1, 3, H, W) RGB in [0, 1], as ``ucfnet infer``
feeds them; outputs ``disparity`` and ``sigma`` (1, H, W) in pixels, and ``area`` (1, H, W), the
area-level uncertainty, with ``with_area``.

Needs the ``export`` extra: ``pip install -e ".[export]"`` (onnx, onnxscript, onnxruntime).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn

from ucfnet.errors import CheckpointError, UCFNetError
from ucfnet.io.atomic import atomic_path
from ucfnet.io.checkpoints import load_checkpoint
from ucfnet.io.pixel_limit import max_pixels
from ucfnet.models.ops.switch import use_kernels

#: the ONNX opset of the exported graph (the dynamo exporter's default in torch 2.13)
OPSET = 18
INPUTS = ("left", "right")


class ExportError(UCFNetError, RuntimeError):
    """The export could not run (a missing optional package, or the exporter failed)."""


class _Exported(nn.Module):
    """The network as a function of two image tensors, returning plain tensors for the graph."""

    def __init__(self, stereo: nn.Module, area: nn.Module | None) -> None:
        super().__init__()
        self.stereo, self.area = stereo, area

    def forward(self, left: torch.Tensor, right: torch.Tensor) -> tuple[torch.Tensor, ...]:
        output = self.stereo(left, right)
        disparity, sigma = output["disparity"], output["uncertainty"]
        if self.area is None:
            return disparity, sigma
        return disparity, sigma, self.area.probability(left, disparity, sigma)


@dataclass(frozen=True)
class ExportResult:
    path: Path
    outputs: tuple[str, ...]
    height: int
    width: int
    opset: int
    size_bytes: int


def _require(module: str) -> None:
    try:
        __import__(module)
    except ImportError as error:
        raise ExportError(f"ONNX export needs {module}: pip install -e \".[export]\" ({error})") from error


def minimum_bytes(stereo: nn.Module, height: int, width: int) -> int:
    """A lower bound of the memory a forward at ``height``×``width`` allocates: the two float32
    input images and the 1/2-scale cascade stage's combined volume (group-wise correlation plus
    both views' concatenated features, on its hypothesis planes), the largest tensor of the pass."""
    stage = stereo.stage1
    channels = stage.groups + 2 * stereo.features.plan[1].concat_channels
    volume = channels * stage.planes * math.ceil(height / 2) * math.ceil(width / 2)
    return 4 * (2 * 3 * height * width + volume)


def available_memory_bytes() -> int | None:
    """The memory the OS reports available (``MemAvailable``), or None where it cannot say."""
    try:
        with open("/proc/meminfo", encoding="utf-8") as handle:
            for line in handle:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        return None
    return None


def export_onnx(checkpoint_path: str | os.PathLike[str], out_path: str | os.PathLike[str], height: int, width: int,
                with_area: bool = False) -> ExportResult:
    """Write the checkpoint's network as ONNX to ``out_path`` (atomically: a failed export leaves nothing)."""
    for module in ("onnx", "onnxscript"):
        _require(module)
    import onnx

    if height < 1 or width < 1:
        raise ExportError(f"--height {height} --width {width}: expected a positive image size")
    if height * width > max_pixels():
        raise ExportError(f"--height {height} --width {width}: {height * width / 1e6:.1f} MP exceeds the pixel"
                          f" limit of {max_pixels() / 1e6:.1f} MP (raise --max-pixels)")
    checkpoint = load_checkpoint(checkpoint_path, "cpu")
    if checkpoint.stereo is None:
        raise CheckpointError(f"checkpoint {checkpoint_path}: it holds no stereo network to export")
    needed, available = minimum_bytes(checkpoint.stereo, height, width), available_memory_bytes()
    if available is not None and needed > available:
        raise ExportError(f"--height {height} --width {width}: tracing the network needs at least"
                          f" {needed / 2**30:.1f} GiB (its two inputs and the 1/2-scale cascade volume) and this"
                          f" machine has {available / 2**30:.1f} GiB available; export a smaller size")
    if with_area and checkpoint.area is None:
        raise CheckpointError(f"checkpoint {checkpoint_path}: it holds no area network (export without --area)")
    outputs = ("disparity", "sigma", "area") if with_area else ("disparity", "sigma")
    model = _Exported(checkpoint.stereo, checkpoint.area if with_area else None).eval()
    generator = torch.Generator().manual_seed(0)
    example = tuple(torch.rand(1, 3, height, width, generator=generator) for _ in INPUTS)
    out_path = Path(out_path)
    # atomic_path: a temporary sibling renamed into place, with the usual umask-based mode (0644)
    with atomic_path(out_path, suffix=".onnx") as tmp, use_kernels("reference"), torch.no_grad():
        try:
            torch.onnx.export(model, example, str(tmp), dynamo=True, opset_version=OPSET,
                              input_names=list(INPUTS), output_names=list(outputs), external_data=False,
                              verbose=False)
        except Exception as error:  # the exporter raises many types; name the checkpoint and size
            raise ExportError(f"exporting {checkpoint_path} at {height}x{width} failed: {error}") from error
        onnx.checker.check_model(str(tmp))
    return ExportResult(out_path, outputs, height, width, OPSET, out_path.stat().st_size)


def onnx_session(path: str | os.PathLike[str], threads: int = 0):  # -> onnxruntime.InferenceSession
    """An onnxruntime CPU session for an exported graph (``threads`` 0 = onnxruntime's default)."""
    _require("onnxruntime")
    import onnxruntime as ort

    options = ort.SessionOptions()
    if threads:
        options.intra_op_num_threads = threads
        options.inter_op_num_threads = 1
    return ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])


def run_onnx(session, left: np.ndarray, right: np.ndarray) -> dict[str, np.ndarray]:
    """Outputs of an exported graph for H×W×3 float RGB images in [0, 1], as H×W maps."""
    feed = {name: np.ascontiguousarray(image.transpose(2, 0, 1)[None], dtype=np.float32)
            for name, image in zip(INPUTS, (left, right))}
    names = [output.name for output in session.get_outputs()]
    return {name: value[0] for name, value in zip(names, session.run(names, feed))}
