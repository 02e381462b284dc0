"""Which kernels compute the networks: the fast CPU kernels of this folder, or PyTorch's stock ops.

One process-wide switch, ``fast`` (default) or ``reference``: the param ``model.kernels`` sets
it in every stage, the environment variable ``UCFNET_KERNELS`` in tools (``ucfnet infer``,
benchmarks, an export), and :func:`use_kernels` for a block of code. Even under ``fast`` a kernel
of this folder runs only where it was written and checked for: a CPU float32 tensor, outside
autocast, on a PyTorch that has the internals it calls. Everything else (CUDA, fp16 or bf16,
autocast, a PyTorch without those internals) takes PyTorch's own op, so ``reference`` is what
every other device and dtype gets anyway.
"""

from __future__ import annotations

import contextlib
import os
import warnings
from collections.abc import Iterator
from functools import cache

import torch

KERNELS = ("fast", "reference")
KERNELS_ENV = "UCFNET_KERNELS"


def _checked(mode: str, source: str) -> str:
    if mode not in KERNELS:
        raise ValueError(f"{source}: kernels must be one of {', '.join(KERNELS)} (got {mode!r})")
    return mode


_mode = _checked(os.environ.get(KERNELS_ENV, "fast"), KERNELS_ENV)


def kernels() -> str:
    """The kernels in force: ``fast`` or ``reference``."""
    return _mode


def set_kernels(mode: str) -> None:
    """Switch every network of this process to ``mode`` (``fast`` or ``reference``)."""
    global _mode
    _mode = _checked(mode, "set_kernels")


@contextlib.contextmanager
def use_kernels(mode: str) -> Iterator[None]:
    """``mode`` for the duration of the block, then the previous setting again."""
    previous = kernels()
    set_kernels(mode)
    try:
        yield
    finally:
        set_kernels(previous)


@cache
def internals_available() -> bool:
    """Whether this PyTorch has the internals the fast kernels call (checked once; a warning if not)."""
    missing = [name for name, present in (
        ("torch.mkldnn_convolution", hasattr(torch, "mkldnn_convolution")),
        ("oneDNN", torch.backends.mkldnn.is_available()),
        ("torch.native_batch_norm", hasattr(torch, "native_batch_norm")),
        ("aten.native_batch_norm_backward", hasattr(torch.ops.aten, "native_batch_norm_backward")),
        ("nn.Conv3d._conv_forward", hasattr(torch.nn.Conv3d, "_conv_forward")),
    ) if not present]
    if missing:
        warnings.warn(f"PyTorch {torch.__version__} lacks {', '.join(missing)}: the networks use PyTorch's"
                      " own ops (the reference kernels)", RuntimeWarning, stacklevel=2)
    return not missing


def fast_kernels_for(x: torch.Tensor) -> bool:
    """Whether a fast kernel may compute on ``x``: ``fast`` kernels, a CPU float32 tensor, no
    autocast, and the PyTorch internals present."""
    return (
        _mode == "fast"
        and x.device.type == "cpu"
        and x.dtype == torch.float32
        and not torch.is_autocast_enabled("cpu")
        and internals_available()
    )
