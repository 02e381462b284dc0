"""Multi-process training under ``torchrun``: detection from the environment, no code change.

``torchrun`` sets ``WORLD_SIZE``, ``RANK`` and ``LOCAL_RANK``; without them the run is a single
process. Gloo is used on CPU, NCCL on CUDA (one device a process, ``cuda:LOCAL_RANK``).
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import torch
import torch.distributed as dist

from ucfnet.errors import ConfigError
from ucfnet.runtime.devices import resolve_device


@dataclass(frozen=True)
class DistributedContext:
    """Where this process stands in the run."""

    rank: int = 0
    world_size: int = 1
    local_rank: int = 0

    @property
    def is_main(self) -> bool:
        """Only the main process writes checkpoints, logs and progress bars."""
        return self.rank == 0

    @property
    def enabled(self) -> bool:
        return self.world_size > 1


def _env_int(name: str, default: int) -> int:
    raw = os.environ.get(name)
    if raw is None or raw == "":
        return default
    try:
        return int(raw)
    except ValueError as exc:
        raise ConfigError(f"environment variable {name}={raw!r} must be an integer (torchrun sets it)") \
            from exc


def context_from_env() -> DistributedContext:
    """Read ``WORLD_SIZE`` / ``RANK`` / ``LOCAL_RANK`` (all absent means one process)."""
    world = _env_int("WORLD_SIZE", 1)
    rank = _env_int("RANK", 0)
    local = _env_int("LOCAL_RANK", rank)
    if world < 1 or not 0 <= rank < world:
        raise ConfigError(f"RANK={rank} / WORLD_SIZE={world}: expected 0 <= RANK < WORLD_SIZE")
    return DistributedContext(rank=rank, world_size=world, local_rank=local)


def setup(device_spec: str) -> tuple[DistributedContext, torch.device]:
    """Resolve the device of this process and join the process group when there are several."""
    ctx = context_from_env()
    device = resolve_device(device_spec)
    if device.type == "cuda" and ctx.enabled:
        device = torch.device("cuda", ctx.local_rank % torch.cuda.device_count())
    if device.type == "cuda":
        torch.cuda.set_device(device)
    if ctx.enabled and not dist.is_initialized():
        dist.init_process_group(backend="nccl" if device.type == "cuda" else "gloo")
    return ctx, device


def mean_across(value: torch.Tensor, ctx: DistributedContext) -> torch.Tensor:
    """The mean of a tensor over all processes (itself when single-process)."""
    if not ctx.enabled:
        return value
    value = value.detach().clone()
    dist.all_reduce(value, op=dist.ReduceOp.SUM)
    return value / ctx.world_size


def barrier(ctx: DistributedContext) -> None:
    """Wait for every process (no-op when single-process)."""
    if ctx.enabled:
        dist.barrier()


def shard_positions(step: int, batch_size: int, ctx: DistributedContext) -> range:
    """Stream positions of this process's share of global batch ``step``.

    Global batch ``step`` holds positions ``[step·G, (step+1)·G)`` with ``G = batch_size · world``;
    rank ``r`` takes the ``r``-th contiguous slice, so the union over ranks is exactly the batch a
    single process with batch ``G`` would take.
    """
    start = step * batch_size * ctx.world_size + ctx.rank * batch_size
    return range(start, start + batch_size)
