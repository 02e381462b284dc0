"""Throughput of `ucfnet infer --dataset` (pairs/s) on motorcycle-sized pairs (500×741).

A ``pairs:`` folder of ``--pairs`` copies of scikit-image's Middlebury motorcycle pair (each copy
one pixel apart, so every copy is its own pair id) is inferred ``--runs`` times, each run into a
fresh output folder so nothing is skipped; the median is printed. pairs/s counts each written
pair's read, forward and writes (``pairs_per_second`` of the run record); the whole-run figure
adds the scan and the checkpoint load. Run from the repository root::

    python benchmarks/infer_folder.py [--checkpoint runs/iterate/model.pt] [--pairs 4] [--runs 3]
                                      [--max-disp 256 --net-width 1.0] [--device auto] [--threads N]

Without ``--checkpoint`` a freshly initialised UCFNet (``--max-disp``, ``--net-width``) with an
area net is timed: the speed does not depend on the weights.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
from pathlib import Path

import numpy as np
import torch
from skimage import data

from ucfnet.data.formats import write_image
from ucfnet.inference.folder import infer_folder
from ucfnet.io.checkpoints import load_checkpoint, save_checkpoint
from ucfnet.models.area.network import AreaUncertaintyNet
from ucfnet.models.stereo.network import UCFNet
from ucfnet.runtime.devices import resolve_device


def _write_pairs(folder: Path, n: int) -> tuple[int, int]:
    left, right, _ = data.stereo_motorcycle()
    for side in ("left", "right"):
        (folder / side).mkdir(parents=True)
    for index in range(n):
        copy = left.copy()
        copy[0, 0, 0] = index % 256  # a distinct content hash, hence pair id, per copy
        copy[0, 1, 0] = index // 256
        write_image(folder / "left" / f"{index:04d}.png", copy.astype(np.float32) / 255.0)
        write_image(folder / "right" / f"{index:04d}.png", right.astype(np.float32) / 255.0)
    return left.shape[0], left.shape[1]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--checkpoint", type=Path, default=None, help="a ucfnet checkpoint (default: a fresh net)")
    parser.add_argument("--pairs", type=int, default=4, help="pairs in the folder (default: 4)")
    parser.add_argument("--runs", type=int, default=3, help="timed runs, median printed (default: 3)")
    parser.add_argument("--max-disp", type=int, default=256, help="fresh net's max_disp (default: 256)")
    parser.add_argument("--net-width", type=float, default=1.0, help="fresh net's width (default: 1.0)")
    parser.add_argument("--device", default="auto", help="auto, cpu or cuda:N (default: auto)")
    parser.add_argument("--threads", type=int, default=None, help="torch CPU threads (default: torch's)")
    args = parser.parse_args()
    if args.threads is not None:
        torch.set_num_threads(args.threads)
    device = resolve_device(args.device)
    with tempfile.TemporaryDirectory(prefix="ucfnet-infer-folder-") as tmp:
        work = Path(tmp)
        height, width = _write_pairs(work / "pairs", args.pairs)
        checkpoint_path = args.checkpoint
        if checkpoint_path is None:
            torch.manual_seed(0)
            checkpoint_path = save_checkpoint(
                work / "model.pt", stereo=UCFNet(max_disp=args.max_disp, width=args.net_width),
                area=AreaUncertaintyNet(width=args.net_width, disparity_scale=float(args.max_disp)))
        checkpoint = load_checkpoint(checkpoint_path, device)
        spec = f"pairs:{work / 'pairs'}"
        infer_folder(checkpoint_path, spec, work / "warm-up", device=device, checkpoint=checkpoint)  # warm-up
        per_pair, whole = [], []
        for run_index in range(args.runs):
            run = infer_folder(checkpoint_path, spec, work / f"run{run_index}", device=device, checkpoint=checkpoint)
            per_pair.append(run.pairs_per_second)
            whole.append(len(run.written) / run.seconds)
    model = str(args.checkpoint) if args.checkpoint is not None else \
        f"fresh UCFNet(max_disp={args.max_disp}, width={args.net_width}) + area net"
    print(f"ucfnet infer --dataset: {args.pairs} pairs of {width}x{height}, {model}, {device},"
          f" {torch.get_num_threads()} threads")
    print(f"  pairs/s (read + forward + write), median of {args.runs}: {statistics.median(per_pair):.3f}"
          f"  (runs: {', '.join(f'{v:.3f}' for v in per_pair)})")
    print(f"  pairs/s (whole run, scan and checkpoint load included): {statistics.median(whole):.3f}")


if __name__ == "__main__":
    main()
