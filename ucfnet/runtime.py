"""What every stage does before its work: validate params, pin threads, seed, pick the device.

Also the one place that turns a user-caused :class:`~ucfnet.errors.UCFNetError` into a single
clear line on stderr and a non-zero exit, instead of a traceback.
"""

from __future__ import annotations

import argparse
import logging
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import torch

from ucfnet.allocator import keep_freed_memory
from ucfnet.config import Params, load_params, params_hash
from ucfnet.data.manifest import read_manifest
from ucfnet.data.pairs import StereoPair
from ucfnet.data.specs import manifest_path, spec_name
from ucfnet.devices import resolve_device
from ucfnet.errors import DatasetError, UCFNetError
from ucfnet.training.schedules import LoopOptions
from ucfnet.training.seeding import seed_everything

DATA_ROOT = Path("data")
RUNS = Path("runs")
METRICS = Path("metrics")

log = logging.getLogger("ucfnet")


@dataclass(frozen=True)
class StageContext:
    """Validated params and the resolved runtime of one stage run."""

    name: str
    params: Params
    device: torch.device
    data_root: Path = DATA_ROOT


def start_stage(name: str, params_path: str | Path = "params.yaml") -> StageContext:
    """Validate params.yaml (before any work), then set the allocator, threads, seeds and the device."""
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    params = load_params(params_path)
    keep_freed_memory()
    if params.common.num_threads:
        torch.set_num_threads(params.common.num_threads)
    seed_everything(params.common.seed)
    device = resolve_device(params.common.device)
    log.info("stage %s on %s (%d threads)", name, device, torch.get_num_threads())
    return StageContext(name=name, params=params, device=device)


def run_stage(main: Callable[[], None]) -> None:
    """Run a stage's ``main``; a user-caused error becomes one line on stderr and exit code 2."""
    try:
        main()
    except UCFNetError as exc:
        print(f"error: {exc}", file=sys.stderr)
        raise SystemExit(2) from None


def dataset_pairs(spec: str, data_root: Path = DATA_ROOT) -> list[StereoPair]:
    """The pairs of a dataset spec, read through the manifest the ``manifests`` stage wrote."""
    path = manifest_path(spec_name(spec), data_root)
    if not path.is_file():
        raise DatasetError(f"dataset {spec!r} has no manifest at {path}; run `dvc repro manifests` first")
    return read_manifest(path)


def target_pairs(params: Params, data_root: Path = DATA_ROOT) -> list[StereoPair]:
    """Every adaptation target pair (``targets`` in params), each pair once."""
    pairs: dict[str, StereoPair] = {}
    for spec in params.targets:
        for pair in dataset_pairs(spec, data_root):
            pairs.setdefault(pair.pair_id, pair)
    return list(pairs.values())


def parse_round(description: str | None) -> str:
    """The ``--round rK`` argument of the per-round stages (predict, filter, adapt)."""
    parser = argparse.ArgumentParser(description=description)
    parser.add_argument("--round", required=True, help="round name from params.yaml (r1, r2, …)")
    return parser.parse_args().round


def round_dir(round_name: str) -> Path:
    """Folder of one adaptation round's outputs."""
    return RUNS / "rounds" / round_name


def loop_options(params: Params, batch_size: int, checkpoint_every: int = 100, num_workers: int = 0) -> LoopOptions:
    """The training-loop options of a stage from the common params."""
    return LoopOptions(
        seed=params.common.seed, batch_size=batch_size, device=params.common.device,
        amp=params.common.mixed_precision, checkpoint_every=checkpoint_every, num_workers=num_workers,
    )


def resume_path(stage_dir: Path, *fingerprints: object) -> Path:
    """The resume checkpoint of a training stage, keyed by what the run depends on.

    A changed param or input model gives another file, so a stale resume state is never picked up.
    """
    return stage_dir / f"resume-{params_hash({'parts': [str(part) for part in fingerprints]})}.pt"


def finish_training(resume: Path) -> None:
    """Drop the resume checkpoint once the stage's final model is written."""
    resume.unlink(missing_ok=True)
