"""Time and memory of one UCFNet training step (forward, stage losses, backward, Adam).

Prints the median step time and the peak resident memory (RSS high-water mark) for the
paper-size setting (256×512 crop, batch 1, max_disp 256, width 1.0) and for the default
profile's pre-training step (crop, batch, max_disp and width read from ``params.yaml``). Each
setting runs in its own process, so one peak does not hide the other::

    python benchmarks/train_step.py --repeats 5           # both settings, 2 threads
    python benchmarks/train_step.py --only small --small-height 192 --small-width-px 384
    python benchmarks/train_step.py --only small --device cuda --amp
    python benchmarks/train_step.py --return-freed-memory # without ucfnet.runtime.allocator's settings

A benchmark, not a test: on a shared machine take the medians as indicative; the CPU time per
step (all threads) is less sensitive to other jobs than the wall time.
"""

from __future__ import annotations

import argparse
import json
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

import torch

from ucfnet.config import load_params
from ucfnet.runtime.allocator import keep_freed_memory

PARAMS = Path(__file__).resolve().parents[1] / "params.yaml"


def _peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux reports KiB


def measure(max_disp: int, width: float, height: int, width_px: int, batch: int, repeats: int, warmup: int,
            device_spec: str, amp: bool, kernels: str = "fast") -> dict[str, float]:
    """Run ``warmup + repeats`` steps in this process and return the timings and the RSS peak."""
    from ucfnet.config import PretrainParams
    from ucfnet.models.ops.switch import set_kernels
    from ucfnet.models.stereo.network import UCFNet
    from ucfnet.runtime.devices import resolve_device
    from ucfnet.training.stereo import stage_loss

    set_kernels(kernels)
    device = resolve_device(device_spec)
    torch.manual_seed(0)
    model = UCFNet(max_disp=max_disp, width=width).to(device).train()
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-3, betas=(0.9, 0.999))
    loss_fn = stage_loss(PretrainParams().loss_weights, max_disp)  # every stage and the refined output
    left = torch.rand(batch, 3, height, width_px, device=device)
    right = torch.roll(left, shifts=-8, dims=-1)
    disparity = torch.full((batch, height, width_px), 8.0, device=device)
    batch_dict = {"left": left, "right": right, "disparity": disparity}
    use_amp = amp and device.type == "cuda"
    times, cpu_times = [], []
    for index in range(warmup + repeats):
        if device.type == "cuda":
            torch.cuda.synchronize()
        start, start_cpu = time.perf_counter(), time.process_time()
        with torch.autocast("cuda", dtype=torch.bfloat16, enabled=use_amp):
            loss, _ = loss_fn(model, batch_dict)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        if device.type == "cuda":
            torch.cuda.synchronize()
        if index >= warmup:
            times.append(time.perf_counter() - start)
            cpu_times.append(time.process_time() - start_cpu)
    result = {
        "max_disp": max_disp, "width": width, "height": height, "width_px": width_px, "batch": batch,
        "threads": torch.get_num_threads(), "device": str(device), "amp": use_amp, "kernels": kernels,
        "median_s": statistics.median(times), "min_s": min(times), "max_s": max(times), "steps": len(times),
        # CPU seconds of all threads: less sensitive than wall time to other jobs on a shared machine
        "median_cpu_s": statistics.median(cpu_times),
        "peak_rss_mb": _peak_rss_mb(),
        "parameters": sum(p.numel() for p in model.parameters()),
    }
    if device.type == "cuda":
        result["peak_cuda_mb"] = torch.cuda.max_memory_allocated(device) / 2**20
    return result


def _child(args: argparse.Namespace, which: str) -> dict[str, float]:
    prefix = "" if which == "paper" else "small_"
    command = [
        sys.executable, __file__, "--child",
        "--max-disp", str(getattr(args, f"{prefix}max_disp")), "--width", str(getattr(args, f"{prefix}width")),
        "--height", str(getattr(args, f"{prefix}height")), "--width-px", str(getattr(args, f"{prefix}width_px")),
        "--batch", str(getattr(args, f"{prefix}batch")), "--repeats", str(args.repeats), "--warmup", str(args.warmup),
        "--threads", str(args.threads), "--device", args.device,
        "--kernels", args.kernels,
    ] + (["--amp"] if args.amp else []) + (["--return-freed-memory"] if args.return_freed_memory else [])
    out = subprocess.run(command, check=True, capture_output=True, text=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def main() -> None:
    default = load_params(PARAMS)
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--max-disp", type=int, default=256)
    parser.add_argument("--width", type=float, default=1.0)
    parser.add_argument("--height", type=int, default=256)
    parser.add_argument("--width-px", type=int, default=512)
    parser.add_argument("--small-max-disp", type=int, default=default.model.max_disp)
    parser.add_argument("--small-width", type=float, default=default.model.width)
    parser.add_argument("--small-height", type=int, default=default.pretrain.crop[0])
    parser.add_argument("--small-width-px", type=int, default=default.pretrain.crop[1])
    parser.add_argument("--small-batch", type=int, default=default.pretrain.batch_size)
    parser.add_argument("--batch", type=int, default=1)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--warmup", type=int, default=1)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--amp", action="store_true", help="bf16 autocast (CUDA only)")
    parser.add_argument("--only", choices=("paper", "small"), help="run one setting")
    parser.add_argument("--kernels", choices=("fast", "reference"), default="fast", help="the model.kernels build")
    parser.add_argument("--return-freed-memory", action="store_true",
                        help="leave glibc malloc as it is (no ucfnet.runtime.allocator settings)")
    parser.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        if not args.return_freed_memory:
            keep_freed_memory()
        torch.set_num_threads(args.threads)
        print(json.dumps(measure(args.max_disp, args.width, args.height, args.width_px, args.batch,
                                 args.repeats, args.warmup, args.device, args.amp, args.kernels)))
        return
    for which in ("paper", "small"):
        if args.only in (None, which):
            r = _child(args, which)
            extra = f", peak CUDA {r['peak_cuda_mb']:.0f} MB" if "peak_cuda_mb" in r else ""
            print(f"{which:5s} {r['height']}x{r['width_px']} batch {r['batch']} max_disp {r['max_disp']} "
                  f"width {r['width']} ({r['parameters'] / 1e6:.2f} M params), {r['threads']} threads, "
                  f"{r['device']}{' bf16' if r['amp'] else ''}, {r['kernels']} kernels: "
                  f"median {r['median_s']:.3f} s/step "
                  f"(min {r['min_s']:.3f}, max {r['max_s']:.3f}, {r['steps']} steps; median CPU time "
                  f"{r['median_cpu_s']:.3f} s), "
                  f"peak RSS {r['peak_rss_mb']:.0f} MB{extra}")
            print(json.dumps(r))


if __name__ == "__main__":
    main()
