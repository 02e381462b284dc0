"""Forward-pass speed and memory of UCFNet on the CPU.

    python benchmarks/forward.py [--height 256] [--width 512] [--max-disp 256] [--net-width 1.0]
                                 [--runs 3] [--threads 2] [--profile]
                                 [--precision fp32|bf16] [--kernels fast|reference]

``--height``/``--width`` are the image size; ``--net-width`` is the network's channel multiplier.

Prints the median forward time over ``--runs`` timed runs after one warm-up (batch 1, under
``torch.inference_mode``), the process's peak RSS (``resource.getrusage``), and the parameter
counts with and without the refinement module. Batch-norm statistics are first calibrated on the
input (see ``calibrate_batch_norm``), as a trained network's would be. ``--profile`` adds torch's per-operator table.

It also counts the forward's floating-point operations (``torch.utils.flop_counter``, one extra
forward; the oneDNN convolutions that ``models/ops`` calls directly are counted with the same
formula as ``aten.convolution``: 2 · output elements · input channels per group · kernel taps),
and prints the achieved GFLOP/s beside this CPU's peak, so the distance to the limit is visible.
The peak is cores × clock × FLOP per cycle per core, with the clock from /proc/cpuinfo (a VM's
reported clock, not a boost clock) and FLOP per cycle from the vector units the CPU flags name
(see ``flop_per_cycle``); ``--peak-gflops`` overrides it.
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
from torch.utils.flop_counter import FlopCounterMode, register_flop_formula
from tqdm import tqdm

from ucfnet.models.ops.switch import use_kernels
from ucfnet.models.stereo.network import UCFNet
from ucfnet.runtime.precision import PRECISIONS, prediction_autocast, set_precision


def _peak_rss_mib() -> float:
    """Peak resident set size of this process (``ru_maxrss`` is KiB on Linux, bytes on macOS)."""
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return peak / (1024.0 * 1024.0) if sys.platform == "darwin" else peak / 1024.0


@register_flop_formula(torch.ops.aten.mkldnn_convolution)
def _mkldnn_conv_flop(x_shape: list[int], w_shape: list[int], *args: object, out_shape: list[int], **kwargs: object
                      ) -> int:
    """FLOPs of ``aten.mkldnn_convolution``: 2 · output elements · (input channels / groups) · taps."""
    taps = 1
    for size in w_shape[2:]:
        taps *= size
    out_elements = 1
    for size in out_shape:
        out_elements *= size
    return 2 * out_elements * w_shape[1] * taps


def _cpu_flags() -> set[str]:
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as info:
            for line in info:
                if line.startswith("flags"):
                    return set(line.split(":", 1)[1].split())
    except OSError:
        pass
    return set()


def _cpuinfo_field(name: str) -> str | None:
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as info:
            for line in info:
                if line.startswith(name):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return None


def flop_per_cycle(flags: set[str], vendor: str | None, family: int | None, model: int | None) -> dict[str, int]:
    """Peak FLOP per cycle per core for fp32 and bf16, from the vector units the flags name.

    fp32: two FMA units of the widest vector width (an FMA is 2 FLOP): AVX-512 16 lanes → 64,
    AVX2 8 lanes → 32; AMD Zen 1 / Zen+ (family 23, model < 0x30) split 256-bit ops over 128-bit
    units → 16. bf16: AMX tiles 1024 (Intel's figure per core), AVX512-BF16 dot products 128
    (two bf16 products per fp32 lane), else the fp32 figure (bf16 is converted to fp32).
    """
    if "avx512f" in flags:
        fp32 = 64
    elif "avx2" in flags and "fma" in flags:
        zen1 = vendor == "AuthenticAMD" and family == 23 and model is not None and model < 0x30
        fp32 = 16 if zen1 else 32
    else:
        fp32 = 8
    if "amx_bf16" in flags:
        bf16 = 1024
    elif "avx512_bf16" in flags:
        bf16 = 128
    else:
        bf16 = fp32
    return {"fp32": fp32, "bf16": bf16}


def cpu_peak_gflops(threads: int) -> tuple[dict[str, float], str]:
    """This CPU's peak GFLOP/s on ``threads`` cores (fp32, bf16) and how it was derived."""
    mhz = float(_cpuinfo_field("cpu MHz") or 0.0)
    family, model = _cpuinfo_field("cpu family"), _cpuinfo_field("model\t")
    per_cycle = flop_per_cycle(_cpu_flags(), _cpuinfo_field("vendor_id"), int(family) if family else None,
                               int(model) if model else None)
    peak = {kind: threads * mhz / 1000.0 * value for kind, value in per_cycle.items()}
    how = (f"{threads} cores x {mhz / 1000.0:.2f} GHz x {per_cycle['fp32']} fp32 / {per_cycle['bf16']} bf16"
           " FLOP per cycle")
    return peak, how


def count_flops(model: nn.Module, left: torch.Tensor, right: torch.Tensor) -> tuple[int, dict[str, int]]:
    """Total FLOPs of one forward and the five largest contributions by operator."""
    with torch.inference_mode(), FlopCounterMode(display=False) as counter:
        model(left, right)
    by_op = {str(op): int(n) for op, n in counter.get_flop_counts().get("Global", {}).items()}
    top = dict(sorted(by_op.items(), key=lambda item: -item[1])[:5])
    return int(counter.get_total_flops()), top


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
    parser.add_argument("--peak-gflops", type=float, default=None, help="this CPU's fp32 peak, if known better")
    parser.add_argument("--precision", choices=PRECISIONS, default="fp32", help="as ucfnet infer --precision")
    parser.add_argument("--kernels", choices=("fast", "reference"), default="fast", help="the model.kernels build")
    args = parser.parse_args(argv)
    set_precision(args.precision)
    with use_kernels(args.kernels):
        _run(args)


def _run(args: argparse.Namespace) -> None:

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
    with torch.inference_mode(), prediction_autocast(torch.device("cpu")):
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
    flops, top_flops = count_flops(model, left, right)
    peak, how = cpu_peak_gflops(torch.get_num_threads())
    if args.peak_gflops is not None:
        peak, how = {"fp32": args.peak_gflops, "bf16": args.peak_gflops}, "--peak-gflops"
    achieved = flops / statistics.median(times) / 1e9

    print(f"input            1x3x{args.height}x{args.width}, max_disp={args.max_disp}, net width={args.net_width}")
    print(f"threads          {torch.get_num_threads()}, {args.precision}, {args.kernels} kernels")
    print(f"forward median   {statistics.median(times):.3f} s  (runs: {', '.join(f'{t:.3f}' for t in times)})")
    print(f"forward fastest  {min(times):.3f} s  (the least disturbed run on a shared machine)")
    # CPU seconds (all threads) are less sensitive than wall time to other processes on the machine.
    print(f"CPU time median  {statistics.median(cpu_times):.3f} s  (all threads; wall x threads if uncontended)")
    print(f"load average     {' '.join(f'{v:.2f}' for v in os.getloadavg())} on {os.cpu_count()} CPUs")
    print(f"peak RSS         {_peak_rss_mib():.0f} MiB (model built, before any forward: {rss_before:.0f} MiB)")
    print(f"FLOPs            {flops / 1e9:.1f} GFLOP per forward; largest: "
          + ", ".join(f"{op} {n / 1e9:.1f}" for op, n in top_flops.items()))
    print(f"achieved         {achieved:.1f} GFLOP/s = {100 * achieved / peak[args.precision]:.0f} % of the"
          f" {args.precision} peak {peak[args.precision]:.0f} GFLOP/s (fp32 {peak['fp32']:.0f}, bf16"
          f" {peak['bf16']:.0f}; {how})")
    print(f"parameters       {trunk + refinement:,} total, {trunk:,} without refinement, {refinement:,} refinement")


if __name__ == "__main__":
    main()
