"""What every stage does before its work: validate params, pin threads, seed, pick the device.

Also the one place that turns a user-caused :class:`~ucfnet.errors.UCFNetError` into a single
clear line on stderr and a non-zero exit, instead of a traceback.
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import torch

from ucfnet.config import Params, load_params
from ucfnet.errors import UCFNetError
from ucfnet.io.pixel_limit import set_max_pixels
from ucfnet.models.ops.switch import kernels, set_kernels
from ucfnet.runtime.allocator import keep_freed_memory
from ucfnet.runtime.devices import resolve_device
from ucfnet.runtime.lifetime import die_with_parent, hold_stage_lock
from ucfnet.runtime.paths import DATA_ROOT, STAGE_LOCKS
from ucfnet.runtime.precision import precision
from ucfnet.runtime.seeding import seed_everything

log = logging.getLogger("ucfnet")


@dataclass(frozen=True)
class StageContext:
    """Validated params and the resolved runtime of one stage run."""

    name: str
    params: Params
    device: torch.device
    data_root: Path = DATA_ROOT


def start_stage(name: str, params_path: str | Path = "params.yaml", trains: bool = False) -> StageContext:
    """Take the stage's lock (a second copy of the same stage fails at once, naming the holder),
    validate params.yaml (before any work), then set the kernels, the pixel limit, threads, seeds,
    the device and, for a stage that ``trains`` on the CPU, the allocator (measured to help there
    only: ``runtime/allocator.py``). The stages that predict set their precision themselves."""
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    hold_stage_lock(STAGE_LOCKS, name)
    params = load_params(params_path)
    set_kernels(params.model.kernels)
    set_max_pixels(params.common.max_pixels)
    if params.common.num_threads:
        torch.set_num_threads(params.common.num_threads)
    seed_everything(params.common.seed)
    device = resolve_device(params.common.device)
    if trains and device.type == "cpu":
        kept = keep_freed_memory()
        log.info("allocator: %s", "freed memory kept for reuse (CPU training)" if kept else "left as it is")
    log.info("stage %s on %s (%d threads, %s kernels, %s prediction)", name, device, torch.get_num_threads(),
             kernels(), precision())
    return StageContext(name=name, params=params, device=device)


def _exit_on_sigterm(signum: int, _frame: object) -> None:
    raise SystemExit(128 + signum)


def run_stage(main: Callable[[], None]) -> None:
    """Run a stage's ``main``; a user-caused error becomes one line on stderr and exit code 2.

    SIGTERM (``kill``, a stopped ``dvc repro``, a cancelled Prefect run) becomes ``SystemExit``, so
    every ``finally`` runs: the atomic writers remove their temporary folders and the outputs already
    there stay as they were (Python's default handler exits without unwinding). The stage also gets
    SIGTERM when its parent dies, even by SIGKILL, so it never outlives a killed ``dvc repro``."""
    signal.signal(signal.SIGTERM, _exit_on_sigterm)
    die_with_parent()
    try:
        main()
    except UCFNetError as exc:
        print(f"error: {exc}", file=sys.stderr)
        raise SystemExit(2) from None


def parse_round(description: str | None) -> str:
    """The ``--round rK`` argument of the per-round stages (predict, filter, adapt)."""
    parser = argparse.ArgumentParser(description=description)
    parser.add_argument("--round", required=True, help="round name from params.yaml (r1, r2, …)")
    return parser.parse_args().round








