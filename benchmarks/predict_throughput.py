"""Throughput of the Dask-sharded predict flow with 1 and 2 workers, and the peak RSS of a worker.

Every measurement gets a fresh local Dask cluster (one thread a worker, separate processes), so
a worker's peak RSS (``ru_maxrss``) belongs to that run alone. The same pairs are predicted at
each worker count; two set sizes show whether a worker's memory grows with the number of pairs
(it should not: a worker holds one shard's pair at a time). Throughput counts the whole flow
(shard tasks, checkpoint loads, gathering the store), not the cluster's start-up or the workers'
first imports. Run from the
repository root::

    python benchmarks/predict_throughput.py            # sizes 8 and 24, workers 1 and 2
    python benchmarks/predict_throughput.py --cluster cli --sizes 24

``--cluster cli`` runs each measurement on a cluster started the way a user with more machines
starts one, from the command line (here both on this machine)::

    dask scheduler --scheduler-file cluster.json --no-dashboard
    dask worker --scheduler-file cluster.json --nworkers 2 --nthreads 1 --no-dashboard
    python -m flows.predict_shards --checkpoint ... --dataset ... --dask-address tcp://HOST:8786
"""

from __future__ import annotations

import argparse
import contextlib
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

# Runs as a script from the repository root; the flows live beside the package, not inside it.
REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
os.environ.setdefault("PREFECT_LOGGING_LEVEL", "WARNING")  # keep the table readable
os.environ.setdefault("PREFECT_SERVER_ANALYTICS_ENABLED", "false")

from distributed import Client, LocalCluster  # noqa: E402
from prefect.testing.utilities import prefect_test_harness  # noqa: E402

from flows.predict_shards import predict_shards_flow  # noqa: E402
from ucfnet.data.formats import write_image  # noqa: E402
from ucfnet.io.checkpoints import save_checkpoint  # noqa: E402
from ucfnet.models.stereo.network import UCFNet  # noqa: E402


def _warm_up() -> None:
    # Import what a shard task needs before the clock starts: module loading is start-up cost.
    import flows.predict_shards  # noqa: F401


def _peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # KiB on Linux


def _write_pairs(folder: Path, n: int, height: int, width: int) -> None:
    rng = np.random.default_rng(0)
    for k in range(n):
        for side in ("left", "right"):
            write_image(folder / side / f"img{k:04d}.png", rng.random((height, width, 3), dtype=np.float32))


@contextlib.contextmanager
def local_cluster(n_workers: int, workdir: Path):
    with LocalCluster(n_workers=n_workers, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        yield cluster.scheduler_address


@contextlib.contextmanager
def cli_cluster(n_workers: int, workdir: Path):
    """``dask scheduler`` and ``dask worker`` processes, as a user starts them; stopped afterwards."""
    dask = Path(sys.executable).with_name("dask")
    info = workdir / f"scheduler-{n_workers}.json"
    info.unlink(missing_ok=True)
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    scheduler = subprocess.Popen([str(dask), "scheduler", "--scheduler-file", str(info), "--no-dashboard",
                                  "--port", "0"], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    workers = None
    try:
        deadline = time.monotonic() + 60
        while not info.is_file() and time.monotonic() < deadline:
            time.sleep(0.2)
        workers = subprocess.Popen([str(dask), "worker", "--scheduler-file", str(info), "--nworkers", str(n_workers),
                                    "--nthreads", "1", "--no-dashboard"], env=env,
                                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        with Client(scheduler_file=str(info)) as client:
            client.wait_for_workers(n_workers, timeout=120)
            yield client.scheduler.address
    finally:
        for process in (workers, scheduler):
            if process is not None:
                process.terminate()
                process.wait(timeout=60)


def measure(workdir: Path, n_pairs: int, n_workers: int, shard_size: int, cluster: str = "local"
            ) -> tuple[float, float]:
    """(pairs per second, largest worker peak RSS in MiB) for one flow run on a fresh cluster."""
    start_cluster = cli_cluster if cluster == "cli" else local_cluster
    with start_cluster(n_workers, workdir) as address, Client(address) as client:
        client.run(_warm_up)
        start = time.perf_counter()
        result = predict_shards_flow(
            checkpoint="model.pt", dataset=f"pairs:pairs{n_pairs}", out_dir=f"out/{n_pairs}-{n_workers}-{cluster}",
            root=str(workdir), shard_size=shard_size, dask_address=address, device="cpu",
        )
        seconds = time.perf_counter() - start
        if result["pairs"] != n_pairs:
            raise RuntimeError(f"predicted {result['pairs']} pairs, expected {n_pairs}")
        peak = max(client.run(_peak_rss_mb).values())
    return n_pairs / seconds, peak


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[8, 24])
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--shard-size", type=int, default=4)
    parser.add_argument("--height", type=int, default=64)
    parser.add_argument("--width", type=int, default=128)
    parser.add_argument("--model-width", type=float, default=0.125, help="UCFNet channel multiplier")
    parser.add_argument("--max-disp", type=int, default=32)
    parser.add_argument("--cluster", choices=("local", "cli", "both"), default="local",
                        help="LocalCluster, or `dask scheduler` / `dask worker` processes (default: local)")
    args = parser.parse_args()
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    with tempfile.TemporaryDirectory(prefix="ucfnet-bench-") as tmp, prefect_test_harness(server_startup_timeout=120):
        workdir = Path(tmp)
        for n in args.sizes:
            _write_pairs(workdir / f"pairs{n}", n, args.height, args.width)
        save_checkpoint(workdir / "model.pt", stereo=UCFNet(max_disp=args.max_disp, width=args.model_width))
        print(f"UCFNet(width={args.model_width}, max_disp={args.max_disp}), {args.height}x{args.width} pairs,"
              f" shard size {args.shard_size}, CPU, {os.cpu_count()} cores visible")
        print(f"{'cluster':>8} {'pairs':>6} {'workers':>8} {'pairs/s':>9} {'worker peak RSS (MiB)':>22}")
        clusters = ("local", "cli") if args.cluster == "both" else (args.cluster,)
        for n in args.sizes:
            for cluster in clusters:
                for workers in args.workers:
                    rate, peak = measure(workdir, n, workers, args.shard_size, cluster)
                    print(f"{cluster:>8} {n:>6} {workers:>8} {rate:>9.2f} {peak:>22.0f}", flush=True)


if __name__ == "__main__":
    main()
