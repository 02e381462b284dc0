"""fp32 against bf16 prediction (``inference.precision`` / ``--precision``) on the labelled targets.

For each precision and target: dense EPE, D1 and bad-2 over every valid ground-truth pixel (pooled
over the target's pairs), the density and D1 of the paper's pseudo-labels (area filter, U_area <
0.2) and of the pixel filter (σ < 0.9), and the median seconds per pair. Run from the repository
root after ``dvc repro`` (the checkpoint needs an area net)::

    python benchmarks/precision_accuracy.py [--checkpoint runs/iterate/model.pt] [--threads 2]

bf16 runs the convolutions in bfloat16 under CPU autocast: native on CPUs with AVX512-BF16 or AMX,
emulated (slower than fp32) elsewhere; the table says which this CPU is.
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import torch

from ucfnet.data.formats import read_disparity, read_image
from ucfnet.evaluation.scoring import pairs_with_ground_truth
from ucfnet.inference.predictor import predict_pair
from ucfnet.io.checkpoints import load_checkpoint
from ucfnet.metrics import ErrorCounts, error_counts
from ucfnet.pseudo_labels.filters import filter_mask
from ucfnet.runtime.precision import PRECISIONS, set_precision

REPO = Path(__file__).resolve().parents[1]
LABELS = (("area", 0.2), ("pixel", 0.9))


def _cpu_bf16() -> str:
    flags = Path("/proc/cpuinfo").read_text().split() if Path("/proc/cpuinfo").is_file() else []
    native = [name for name in ("amx_bf16", "avx512_bf16") if name in flags]
    return f"native ({', '.join(native)})" if native else "emulated (no AVX512-BF16 / AMX on this CPU)"


def measure(checkpoint_path: Path, target: str, data_root: Path, max_pairs: int | None = None):
    """Yield (precision, row) as each is measured: fp32 first, then bf16."""
    checkpoint = load_checkpoint(checkpoint_path, "cpu")
    pairs = pairs_with_ground_truth(target, data_root)[:max_pairs]
    images = [(read_image(p.left), read_image(p.right), read_disparity(p.disparity)) for p in pairs]
    for precision in PRECISIONS:
        set_precision(precision)
        dense, labels = ErrorCounts(), {f"{m}<{t}": [ErrorCounts(), 0, 0] for m, t in LABELS}
        seconds = []
        for left, right, gt in images:
            start = time.perf_counter()
            prediction = predict_pair(checkpoint, left, right, "cpu")
            seconds.append(time.perf_counter() - start)
            dense = dense.add(error_counts(prediction.disparity, gt))
            for method, threshold in LABELS:
                mask = filter_mask(prediction, method, threshold)
                entry = labels[f"{method}<{threshold}"]
                entry[0] = entry[0].add(error_counts(prediction.disparity, gt, mask=mask))
                entry[1] += int(mask.sum())
                entry[2] += mask.size
        set_precision("fp32")
        yield precision, {"dense": dense.as_metrics(), "seconds": statistics.median(seconds), "pairs": len(images),
                          "labels": {name: (kept / total, counts.as_metrics()["d1_all"])
                                     for name, (counts, kept, total) in labels.items()}}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--checkpoint", type=Path, default=REPO / "runs" / "iterate" / "model.pt")
    parser.add_argument("--targets", nargs="+", default=["synthetic-target", "middlebury-motorcycle"])
    parser.add_argument("--data-root", type=Path, default=REPO / "data")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--max-pairs", type=int, default=None,
                        help="the first N labelled pairs of each target (emulated bf16 is slow)")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    print(f"{args.checkpoint}, {args.threads} threads; bf16 here is {_cpu_bf16()}")
    header = f"{'target':<22} {'pairs':>5} {'precision':<9} {'EPE':>6} {'D1 %':>6} {'bad-2 %':>8} {'s/pair':>7}"
    header += "".join(f" {name + ' density':>18} {name + ' D1':>13}" for name in (f"{m}<{t}" for m, t in LABELS))
    print(header)
    for target in args.targets:
        for precision, row in measure(args.checkpoint, target, args.data_root, args.max_pairs):
            dense = row["dense"]
            line = (f"{target:<22} {row['pairs']:>5} {precision:<9} {dense['epe']:>6.2f} {dense['d1_all']:>6.2f}"
                    f" {dense['bad2']:>8.2f} {row['seconds']:>7.2f}")
            line += "".join(f" {100 * density:>17.1f}% {d1:>12.2f}%" for density, d1 in row["labels"].values())
            print(line, flush=True)


if __name__ == "__main__":
    main()
