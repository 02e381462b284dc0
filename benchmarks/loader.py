"""Loader throughput: synthetic-domain generation speed and StereoTrainDataset pairs/s.

Generates a small synthetic source domain in a temporary folder, then times full passes of a
DataLoader over random 256×512 crops with the paper's augmentations, with 0 and 2 workers; prints
the median of several passes.

    python benchmarks/loader.py [--pairs 24] [--passes 3] [--crop 256 512] [--workers 0 2]
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import torch
from torch.utils.data import DataLoader

from ucfnet.data.specs import resolve_dataset
from ucfnet.data.synthetic import generate_synthetic_domain
from ucfnet.data.torch_datasets import StereoTrainDataset


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pairs", type=int, default=24)
    parser.add_argument("--passes", type=int, default=3)
    parser.add_argument("--crop", type=int, nargs=2, default=(256, 512))
    parser.add_argument("--workers", type=int, nargs="+", default=(0, 2))
    parser.add_argument("--batch-size", type=int, default=4)
    args = parser.parse_args()
    torch.set_num_threads(1)
    crop_h, crop_w = args.crop
    # Images a little larger than the crop, so the crops are real random windows.
    height, width = crop_h + 64, crop_w + 128

    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / "synthetic" / "source"
        start = time.perf_counter()
        generate_synthetic_domain(root, "source", args.pairs, height, width, max_disparity=64, seed=0)
        elapsed = time.perf_counter() - start
        print(f"generate: {args.pairs} source pairs at {height}x{width} in {elapsed:.2f} s"
              f" ({args.pairs / elapsed:.1f} pairs/s)")
        pairs = resolve_dataset(f"middlebury:{root}", Path(tmp))
        dataset = StereoTrainDataset(pairs, crop_hw=(crop_h, crop_w), augment=True, seed=0)
        for workers in args.workers:
            rates = []
            for epoch in range(args.passes):
                dataset.set_epoch(epoch)
                loader = DataLoader(dataset, batch_size=args.batch_size, shuffle=False, num_workers=workers)
                start = time.perf_counter()
                n = sum(batch["left"].shape[0] for batch in loader)
                rates.append(n / (time.perf_counter() - start))
            print(f"loader: {workers} worker(s), {crop_h}x{crop_w} crops, batch {args.batch_size}:"
                  f" median {statistics.median(rates):.1f} pairs/s over {args.passes} passes"
                  f" (min {min(rates):.1f}, max {max(rates):.1f})")


if __name__ == "__main__":
    main()
