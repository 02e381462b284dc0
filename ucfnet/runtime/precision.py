"""The arithmetic of prediction: fp32, or bf16 autocast.

One process-wide setting, like the kernel switch: the predict and evaluate stages set it from
``inference.precision``, ``ucfnet infer`` / ``ucfnet evaluate`` from ``--precision``. Training is
not affected (it has ``common.mixed_precision``, CUDA only).

Under bf16 the convolutions and matrix products run in bfloat16 (on CPUs with AVX512-BF16 or AMX
that is the native path; elsewhere oneDNN emulates it, slower than fp32); softmax, reductions and
the outputs stay float32. The fused CPU kernels of ``ucfnet/models/ops`` never run under autocast
(``fast_kernels_for``), so bf16 always takes PyTorch's own ops.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

import torch

PRECISIONS = ("fp32", "bf16")

_precision = "fp32"


def set_precision(precision: str) -> None:
    """Set the process-wide prediction precision (one of :data:`PRECISIONS`)."""
    global _precision
    if precision not in PRECISIONS:
        raise ValueError(f"precision {precision!r}: expected one of {', '.join(PRECISIONS)}")
    _precision = precision


def precision() -> str:
    """The prediction precision in force."""
    return _precision


@contextlib.contextmanager
def prediction_autocast(device: torch.device) -> Iterator[None]:
    """Autocast to bf16 on ``device`` when the precision is bf16; nothing otherwise."""
    if _precision == "bf16":
        with torch.autocast(device.type, dtype=torch.bfloat16):
            yield
    else:
        yield
