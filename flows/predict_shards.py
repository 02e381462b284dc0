"""Prediction over a large unlabelled set, mapped over shards of pairs on a Dask cluster.

Each shard is one Prefect task on a Dask worker: it loads the checkpoint once, runs
:func:`ucfnet.inference.predictor.predict_pairs` over its pairs into a shard folder and returns its rows;
the flow moves every ``<pair_id>.npz`` into one store and writes ``predictions.parquet`` from the
gathered rows, the same layout ``predict@rK`` writes, the whole store replaced atomically.

The cluster is a local one (``n_workers`` processes of one thread each) unless ``dask_address``
or the environment variable ``UCFNET_DASK_ADDRESS`` names a running scheduler, e.g.
``tcp://10.0.0.5:8786``; workers there need this repository importable and the data folders on a
shared filesystem at the same paths. Run once::

    python -m flows.predict_shards --checkpoint runs/iterate/model.pt --dataset pairs:data/ingested
"""

from __future__ import annotations

import argparse
import os
import shutil
from pathlib import Path
from typing import Any

import torch
from prefect import flow, get_run_logger, task
from prefect.cache_policies import NO_CACHE
from prefect_dask import DaskTaskRunner

from flows.api_server import api_session
from flows.cli_args import dataset_spec, existing_file, positive_int
from flows.cli_errors import run_with_one_line_errors
from ucfnet.data.pairs import StereoPair
from ucfnet.data.specs import parse_spec, resolve_dataset
from ucfnet.errors import ConfigError, DatasetError
from ucfnet.inference.predictor import predict_pairs
from ucfnet.inference.store import PREDICTION_SCHEMA, PREDICTIONS_TABLE
from ucfnet.io.atomic import atomic_directory
from ucfnet.io.checkpoints import load_checkpoint
from ucfnet.io.tables import read_table, write_rows
from ucfnet.runtime.devices import resolve_device

ADDRESS_ENV = "UCFNET_DASK_ADDRESS"


def shard(pairs: list[StereoPair], shard_size: int) -> list[list[StereoPair]]:
    """Consecutive shards of at most ``shard_size`` pairs."""
    if shard_size < 1:
        raise ConfigError(f"shard_size={shard_size}: expected a positive number of pairs per shard")
    return [pairs[start:start + shard_size] for start in range(0, len(pairs), shard_size)]


def task_runner(n_workers: int = 2, dask_address: str | None = None, processes: bool = True) -> DaskTaskRunner:
    """A runner on the scheduler at ``dask_address`` (or ``$UCFNET_DASK_ADDRESS``), else on a new
    local cluster of ``n_workers`` single-threaded workers (``processes=False``: threads, one process)."""
    address = dask_address or os.environ.get(ADDRESS_ENV) or None
    if address:
        return DaskTaskRunner(address=address)
    if n_workers < 1:
        raise ConfigError(f"n_workers={n_workers}: expected at least one Dask worker")
    return DaskTaskRunner(
        cluster_class="distributed.LocalCluster",
        cluster_kwargs={"n_workers": n_workers, "threads_per_worker": 1, "processes": processes,
                        "dashboard_address": None},
    )


@task(cache_policy=NO_CACHE, task_run_name="predict-shard-{index}")
def predict_shard(checkpoint: str, pairs: list[StereoPair], shard_dir: str, device: str, index: int,
                  torch_threads: int = 1, reuse_from: str | None = None) -> list[dict[str, Any]]:
    """Load the checkpoint once, predict the shard into ``shard_dir`` and return its table rows;
    pairs the store ``reuse_from`` holds from the same model are taken from it."""
    if torch_threads > 0:
        torch.set_num_threads(torch_threads)  # one worker, one core: no oversubscription
    target = resolve_device(device)
    model = load_checkpoint(checkpoint, target)
    predict_pairs(model, pairs, shard_dir, target, reuse_from=reuse_from)
    get_run_logger().info("shard %d: %d pairs predicted into %s", index, len(pairs), shard_dir)
    return read_table(Path(shard_dir) / PREDICTIONS_TABLE, PREDICTION_SCHEMA, "prediction store").to_pylist()


def _resolve_pairs(root: Path, dataset: str, data_root: Path) -> list[StereoPair]:
    kind, folder = parse_spec(dataset)
    if folder is not None and not folder.is_absolute():
        _, question, options = dataset.partition("?")  # ?scale= and the like stay with the spec
        dataset = f"{kind}:{root / folder}{question}{options}"
    pairs = resolve_dataset(dataset, data_root)
    if not pairs:
        raise DatasetError(f"dataset {dataset!r} holds no pairs to predict")
    return pairs


def _gather(store: Path, shard_dirs: list[Path], rows: list[dict[str, Any]]) -> None:
    for shard_dir in shard_dirs:
        for npz in shard_dir.glob("*.npz"):
            os.replace(npz, store / npz.name)  # rows name the npz relative to the store: still valid
        shutil.rmtree(shard_dir)
    write_rows(rows, PREDICTION_SCHEMA, store / PREDICTIONS_TABLE)


@flow(name="ucfnet-predict-shards-on-dask")
def _predict_on_dask(checkpoint: str, dataset: str, root: str, data_root: str, out_dir: str,
                     shard_size: int, device: str, torch_threads: int) -> dict[str, Any]:
    # A subflow only so the task runner can be chosen from the outer flow's parameters; it takes
    # the dataset spec rather than the pairs so the run's recorded parameters stay small.
    base = Path(root)
    shards = shard(_resolve_pairs(base, dataset, base / data_root), shard_size)
    get_run_logger().info("%d shards of up to %d pairs", len(shards), shard_size)
    with atomic_directory(base / out_dir) as store:
        shard_dirs = [store / f"shard-{k:05d}" for k in range(len(shards))]
        futures = [
            predict_shard.submit(checkpoint, pairs, str(shard_dir), device, k, torch_threads, str(base / out_dir))
            for k, (pairs, shard_dir) in enumerate(zip(shards, shard_dirs))
        ]
        rows = [row for future in futures for row in future.result()]  # shard order = pair order
        _gather(store, shard_dirs, rows)
    return {"pairs": len(rows), "shards": len(shards), "out_dir": str(base / out_dir)}


@flow(name="ucfnet-predict-shards")
def predict_shards_flow(
    checkpoint: str,
    dataset: str,
    out_dir: str = "runs/predict_shards/predictions",
    root: str = ".",
    data_root: str = "data",
    shard_size: int = 16,
    n_workers: int = 2,
    dask_address: str | None = None,
    processes: bool = True,
    device: str = "auto",
    torch_threads: int = 1,
) -> dict[str, Any]:
    """Predict every pair of ``dataset`` (a dataset spec) with ``checkpoint`` into the store
    ``out_dir``, ``shard_size`` pairs a Dask task. Relative paths are taken under ``root``.

    Returns ``{"pairs", "shards", "out_dir"}``.
    """
    checkpoint_path = Path(root) / checkpoint
    if not checkpoint_path.is_file():
        raise ConfigError(f"checkpoint {checkpoint_path} does not exist (expected a ucfnet checkpoint file)")
    if shard_size < 1:
        raise ConfigError(f"shard_size={shard_size}: expected a positive number of pairs per shard")
    address = dask_address or os.environ.get(ADDRESS_ENV) or None
    get_run_logger().info("predicting on %s", address or f"a local Dask cluster of {n_workers} workers")
    return _predict_on_dask.with_options(task_runner=task_runner(n_workers, address, processes))(
        str(checkpoint_path.resolve()), dataset, root, data_root, out_dir, shard_size, device, torch_threads,
    )


def main(argv: list[str] | None = None) -> None:
    """Command line: run the flow once."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--checkpoint", required=True, type=existing_file, help="a ucfnet checkpoint file")
    parser.add_argument("--dataset", required=True, type=dataset_spec, help="dataset spec, e.g. pairs:data/ingested")
    parser.add_argument("--out-dir", default="runs/predict_shards/predictions")
    parser.add_argument("--shard-size", type=positive_int, default=16)
    parser.add_argument("--workers", type=positive_int, default=2)
    parser.add_argument("--dask-address", default=None, help=f"scheduler address (default: ${ADDRESS_ENV})")
    parser.add_argument("--device", default="auto")
    args = parser.parse_args(argv)

    def run() -> None:
        _resolve_pairs(Path("."), args.dataset, Path("data"))  # a wrong dataset fails before any server starts
        with api_session():
            predict_shards_flow(checkpoint=str(args.checkpoint), dataset=args.dataset, out_dir=args.out_dir,
                                shard_size=args.shard_size, n_workers=args.workers,
                                dask_address=args.dask_address, device=args.device)

    run_with_one_line_errors("predict_shards.py", run)


if __name__ == "__main__":
    main()
