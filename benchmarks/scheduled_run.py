"""A scheduled run's prediction: N target pairs already predicted, k new ones arrive.

For each N it times, in its own process (so each peak RSS belongs to one measurement):

* ``full``: predicting all N + k pairs into an empty store (what every scheduled run did before
  the store was keyed by model and pair);
* ``incremental``: the same call on a store that already holds the N pairs from the same model
  (``predict_pairs(..., reuse_from=store)``, as the predict stage and the Dask flow run it): only
  the k new pairs go through the network, the N others are hard-linked from the old store.

Pairs are random-texture PNGs at the default target size; the network is the default profile's
(``--checkpoint``, default the pipeline's area-net model, else an untrained one of params.yaml's
model section). Run from the repository root::

    python benchmarks/scheduled_run.py                      # N = 40 and 400, k = 4
    python benchmarks/scheduled_run.py --sizes 40 --new 4 8
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PAIR_HEIGHT, PAIR_WIDTH = 192, 384  # params.yaml prepare.target


def _pairs(folder: Path, n: int):
    import numpy as np

    from ucfnet.data.formats import write_image
    from ucfnet.data.specs import resolve_dataset

    for k in range(n):
        rng = np.random.default_rng(k)  # pair k's content depends on k only: pairs are never duplicates
        for side in ("left", "right"):
            path = folder / side / f"img{k:04d}.png"
            if not path.exists():
                write_image(path, rng.random((PAIR_HEIGHT, PAIR_WIDTH, 3), dtype=np.float32))
    return resolve_dataset(f"pairs:{folder}", folder)


def _checkpoint(path: str | None, workdir: Path):
    import torch

    from ucfnet.config import load_params
    from ucfnet.io.checkpoints import load_checkpoint, save_checkpoint
    from ucfnet.models.stereo.network import UCFNet

    if path is None or not Path(path).is_file():
        model = load_params(REPO / "params.yaml").model
        torch.manual_seed(0)
        path = save_checkpoint(workdir / "model.pt", stereo=UCFNet(max_disp=model.max_disp, width=model.width))
    return load_checkpoint(path, "cpu"), str(path)


def child(args: argparse.Namespace) -> dict[str, object]:
    """One measurement in this process: ``args.mode`` over ``args.n`` + ``args.k`` pairs."""
    import torch

    from ucfnet.inference.predictor import predict_pairs

    torch.set_num_threads(args.threads)
    workdir = Path(args.workdir)
    pairs = _pairs(workdir / "pairs", args.n + args.k)
    checkpoint, path = _checkpoint(args.checkpoint, workdir)
    full_store, store = workdir / f"full-{args.n}", workdir / f"incremental-{args.n}-{args.k}"
    if args.mode == "incremental":
        # the store of the run before: the N old pairs, from the same model (untimed set-up)
        predict_pairs(checkpoint, pairs[:args.n], store, reuse_from=full_store)
    target = full_store if args.mode == "full" else store
    start = time.perf_counter()
    table = predict_pairs(checkpoint, pairs, target, reuse_from=None if args.mode == "full" else store)
    seconds = time.perf_counter() - start
    assert len(table) == args.n + args.k
    return {"mode": args.mode, "n": args.n, "k": args.k, "seconds": seconds, "checkpoint": path,
            "peak_rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sizes", type=int, nargs="+", default=[40, 400], help="pairs already predicted (N)")
    parser.add_argument("--new", type=int, nargs="+", default=[4], help="new pairs (k)")
    parser.add_argument("--checkpoint", default=str(REPO / "runs" / "area_net" / "model.pt"))
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--mode", choices=("full", "incremental"), help=argparse.SUPPRESS)
    parser.add_argument("--n", type=int, help=argparse.SUPPRESS)
    parser.add_argument("--k", type=int, help=argparse.SUPPRESS)
    parser.add_argument("--workdir", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        print(json.dumps(child(args)))
        return
    print(f"predict over N + k pairs of {PAIR_HEIGHT}x{PAIR_WIDTH}, {args.threads} threads, CPU; one process a row")
    print(f"{'N':>5} {'k':>3} {'full s':>8} {'incremental s':>14} {'ratio':>6} {'full peak MiB':>14}"
          f" {'incr. peak MiB':>15}")
    with tempfile.TemporaryDirectory(prefix="ucfnet-scheduled-") as tmp:
        for n in args.sizes:
            for k in args.new:
                rows = {}
                for mode in ("full", "incremental"):
                    command = [sys.executable, __file__, "--child", "--mode", mode, "--n", str(n), "--k", str(k),
                               "--workdir", tmp, "--threads", str(args.threads), "--checkpoint", args.checkpoint]
                    done = subprocess.run(command, capture_output=True, text=True,
                                          env={**os.environ, "TQDM_DISABLE": "1"})
                    if done.returncode:
                        raise SystemExit(f"{mode} N={n} k={k} failed:\n{done.stderr}")
                    rows[mode] = json.loads(done.stdout.strip().splitlines()[-1])
                full, incremental = rows["full"], rows["incremental"]
                print(f"{n:>5} {k:>3} {full['seconds']:>8.1f} {incremental['seconds']:>14.2f}"
                      f" {full['seconds'] / incremental['seconds']:>6.0f} {full['peak_rss_mib']:>14.0f}"
                      f" {incremental['peak_rss_mib']:>15.0f}", flush=True)
        print(f"checkpoint: {rows['full']['checkpoint']}")


if __name__ == "__main__":
    main()
