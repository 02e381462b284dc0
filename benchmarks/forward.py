"""Forward-pass speed and memory of UCFNet on the CPU.

    python benchmarks/forward.py [--height 256] [--width 512] [--max-disp 256] [--net-width 1.0]
                                 [--runs 3] [--threads 2] [--profile]

``--height``/``--width`` are the image size; ``--net-width`` is the network's channel multiplier.

Prints the median forward time over ``--runs`` timed runs after one warm-up (batch 1, under
``torch.inference_mode``), the process's peak RSS (``resource.getrusage``), and the parameter
counts with and without the refinement module. Batch-norm statistics are first calibrated on the
input (see ``calibrate_batch_norm``), as a trained network's would be. ``--profile`` adds torch's per-operator table.
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import sys
import time

import torch
from torch import nn
from tqdm import tqdm

from ucfnet.models.stereo.network import UCFNet


def _peak_rss_mib() -> float:
    """Peak resident set size of this process (``ru_maxrss`` is KiB on Linux, bytes on macOS)."""
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return peak / (1024.0 * 1024.0) if sys.platform == "darwin" else peak / 1024.0


def calibrate_batch_norm(model: UCFNet, left: torch.Tensor, right: torch.Tensor) -> None:
    """Set every batch norm's running statistics to those of one pass over the input.

    A freshly initialised network in eval mode normalises with mean 0 / variance 1, so its
    activations grow layer after layer to magnitudes where Mish's exp underflows into subnormal
    floats, which are many times slower. Calibrated statistics give the activation scales of a
    trained network, so the timing reflects real use.
    """
    norms = [m for m in model.modules() if isinstance(m, nn.modules.batchnorm._BatchNorm)]
    for norm in norms:
        norm.reset_running_stats()
        norm.momentum = None  # cumulative average: after one batch, exactly its statistics
    model.train()
    with torch.no_grad():
        model(left, right)
    for norm in norms:
        norm.momentum = 0.1
    model.eval()


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--height", type=int, default=256, help="image height in pixels")
    parser.add_argument("--width", type=int, default=512, help="image width in pixels")
    parser.add_argument("--net-width", type=float, default=1.0, help="network channel multiplier (1.0 = paper)")
    parser.add_argument("--max-disp", type=int, default=256)
    parser.add_argument("--runs", type=int, default=3, help="timed runs after one warm-up")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--profile", action="store_true", help="print torch.profiler's operator table")
    args = parser.parse_args(argv)

    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    model = UCFNet(max_disp=args.max_disp, width=args.net_width).eval()
    trunk = sum(p.numel() for p in model.trunk_parameters())
    refinement = sum(p.numel() for p in model.refinement_parameters())
    left = torch.rand(1, 3, args.height, args.width)
    right = torch.roll(left, shifts=-8, dims=-1)
    rss_before = _peak_rss_mib()
    calibrate_batch_norm(model, left, right)

    times, cpu_times = [], []
    with torch.inference_mode():
        model(left, right)  # warm-up: allocator and oneDNN kernel selection
        for _ in tqdm(range(args.runs), desc="forward", disable=None):
            start, cpu_start = time.perf_counter(), time.process_time()
            model(left, right)
            times.append(time.perf_counter() - start)
            cpu_times.append(time.process_time() - cpu_start)
        if args.profile:
            from torch.profiler import ProfilerActivity, profile

            with profile(activities=[ProfilerActivity.CPU]) as prof:
                model(left, right)
            print(prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=25))

    print(f"input            1x3x{args.height}x{args.width}, max_disp={args.max_disp}, net width={args.net_width}")
    print(f"threads          {torch.get_num_threads()}")
    print(f"forward median   {statistics.median(times):.3f} s  (runs: {', '.join(f'{t:.3f}' for t in times)})")
    print(f"forward fastest  {min(times):.3f} s  (the least disturbed run on a shared machine)")
    # CPU seconds (all threads) are less sensitive than wall time to other processes on the machine.
    print(f"CPU time median  {statistics.median(cpu_times):.3f} s  (all threads; wall x threads if uncontended)")
    print(f"load average     {' '.join(f'{v:.2f}' for v in os.getloadavg())} on {os.cpu_count()} CPUs")
    print(f"peak RSS         {_peak_rss_mib():.0f} MiB (model built, before any forward: {rss_before:.0f} MiB)")
    print(f"parameters       {trunk + refinement:,} total, {trunk:,} without refinement, {refinement:,} refinement")


if __name__ == "__main__":
    main()
