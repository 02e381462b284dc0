"""Seeds and RNG states.

Every random draw of a training run is a function of (seed, epoch, step, rank): the data order of
an epoch comes from ``epoch_permutation(seed, epoch, n)``, and the global Python / NumPy / torch
generators are re-seeded before every step with ``seed_step(seed, step, rank)``, so dropout and any
augmentation that uses the global generators repeat exactly after a resume. RNG states are also
kept in checkpoints as tensors and lists of ints (loadable with ``torch.load(weights_only=True)``).
"""

from __future__ import annotations

import os
import random
import sys
from typing import Any

import numpy as np
import torch

# Distinct streams so that the data order of epoch k never equals the step seed of step k.
_ORDER_STREAM = 1
_STEP_STREAM = 2


def derive_seed(*parts: int) -> int:
    """A 63-bit seed that mixes ``parts`` (SeedSequence hashing: nearby inputs give unrelated seeds)."""
    words = np.random.SeedSequence([int(p) & 0xFFFFFFFF for p in parts]).generate_state(2, dtype=np.uint32)
    return (int(words[0]) << 31 | int(words[1]) >> 1) & 0x7FFFFFFFFFFFFFFF


def seed_everything(seed: int, deterministic: bool = True) -> None:
    """Seed Python, NumPy and torch, and ask torch for deterministic kernels where it has them.

    ``warn_only`` keeps ops without a deterministic kernel (some CUDA backward passes) usable:
    they warn instead of failing the run.
    """
    seed_globals(derive_seed(seed))
    if deterministic:
        # cuBLAS needs a fixed workspace to be deterministic; it must be set before CUDA starts.
        os.environ.setdefault("CUBLAS_WORKSPACE_CONFIG", ":4096:8")
        deterministic_kernels()
        torch.backends.cudnn.benchmark = False
        torch.backends.cudnn.deterministic = True


def deterministic_kernels() -> None:
    """``torch.use_deterministic_algorithms(True, warn_only=True)``, without the import of
    ``torch._inductor`` that the call makes to set inductor's own flag too: 2.4 s a process, most of a
    small stage's start. Nothing here compiles with inductor, so its flag is left alone while inductor
    is not loaded; once it is (or where torch lacks the C setter), the public call sets both."""
    setter = getattr(torch._C, "_set_deterministic_algorithms", None)
    if setter is None or "torch._inductor.config" in sys.modules:
        torch.use_deterministic_algorithms(True, warn_only=True)
    else:
        setter(True, warn_only=True)


def seed_globals(value: int) -> None:
    """Seed the global Python, NumPy and torch generators from one integer."""
    random.seed(value)
    np.random.seed(value & 0xFFFFFFFF)
    torch.manual_seed(value)


def seed_step(seed: int, step: int, rank: int = 0) -> None:
    """Re-seed the global generators for one training step (dropout, global-RNG augmentation)."""
    seed_globals(derive_seed(seed, _STEP_STREAM, step, rank))


def epoch_permutation(seed: int, epoch: int, n: int) -> torch.Tensor:
    """The data order of ``epoch``: a permutation of ``range(n)`` that depends only on (seed, epoch)."""
    generator = torch.Generator().manual_seed(derive_seed(seed, _ORDER_STREAM, epoch))
    return torch.randperm(n, generator=generator)


def capture_rng_state() -> dict[str, Any]:
    """The global RNG states as tensors and lists of ints (safe for ``weights_only`` loading)."""
    version, mt_state, gauss = random.getstate()
    kind, keys, pos, has_gauss, cached = np.random.get_state()
    state: dict[str, Any] = {
        "python": {"version": int(version), "state": [int(x) for x in mt_state],
                   "gauss": None if gauss is None else float(gauss)},
        "numpy": {"kind": str(kind), "keys": torch.from_numpy(np.asarray(keys, dtype=np.int64)),
                  "pos": int(pos), "has_gauss": int(has_gauss), "cached": float(cached)},
        "torch": torch.get_rng_state(),
    }
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def restore_rng_state(state: dict[str, Any]) -> None:
    """Inverse of ``capture_rng_state``."""
    py = state["python"]
    random.setstate((py["version"], tuple(py["state"]), py["gauss"]))
    npy = state["numpy"]
    keys = npy["keys"].numpy().astype(np.uint32)
    np.random.set_state((npy["kind"], keys, npy["pos"], npy["has_gauss"], npy["cached"]))
    torch.set_rng_state(state["torch"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])
