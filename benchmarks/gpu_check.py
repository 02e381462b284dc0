"""The accelerator check, ready for the day a GPU is lent: speed, memory and finiteness of UCFNet
on CUDA in fp32, bf16 and fp16 autocast, with the reference and the fast build, plus a CPU-vs-CUDA
output comparison. Prints one table; exits 1 when anything is NaN or the outputs disagree.

    python benchmarks/gpu_check.py                      # paper size (256x512, max_disp 256, width 1.0)
    python benchmarks/gpu_check.py --device cpu --height 64 --width 128 --max-disp 32 --net-width 0.125

On CUDA the fast build takes PyTorch's own ops by design (``fast_kernels_for``: the fused kernels
run on CPU float32 only), so its rows must match the reference's; the point of running both is to
show that. Each row: median forward (inference mode) and training step (forward, stage losses,
backward, Adam) over ``--runs`` after one warm-up, the peak memory (CUDA allocator, or RSS on CPU)
and whether every output and gradient is finite. ``--budget-s`` stops adding rows once spent
(default 240 s, so the whole check stays within 5 minutes with start-up).
"""

from __future__ import annotations

import argparse
import contextlib
import resource
import statistics
import sys
import time
from collections.abc import Callable, Iterator

import torch

from ucfnet.config import PretrainParams
from ucfnet.models.ops.switch import use_kernels
from ucfnet.models.stereo.network import UCFNet
from ucfnet.runtime.devices import resolve_device
from ucfnet.training.stereo import stage_loss

PRECISIONS = {"fp32": None, "bf16": torch.bfloat16, "fp16": torch.float16}
#: the CPU-vs-device comparison: largest |Δ disparity| allowed in fp32 (px; TF32 is off for it)
AGREEMENT_PX = 0.05


@contextlib.contextmanager
def _autocast(device: torch.device, precision: str) -> Iterator[None]:
    dtype = PRECISIONS[precision]
    if dtype is None:
        yield
    else:
        with torch.autocast(device.type, dtype=dtype):
            yield


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def _median_seconds(fn: Callable[[], None], device: torch.device, runs: int) -> float:
    fn()  # warm-up (cuDNN autotuning, allocator)
    times = []
    for _ in range(runs):
        _sync(device)
        start = time.perf_counter()
        fn()
        _sync(device)
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def _peak_mib(device: torch.device) -> float:
    if device.type == "cuda":
        return torch.cuda.max_memory_allocated(device) / 2**20
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _inputs(device: torch.device, height: int, width: int) -> dict[str, torch.Tensor]:
    generator = torch.Generator().manual_seed(0)
    left = torch.rand(1, 3, height, width, generator=generator)
    right = torch.roll(left, shifts=-8, dims=-1)
    disparity = torch.full((1, height, width), 8.0)
    return {"left": left.to(device), "right": right.to(device), "disparity": disparity.to(device)}


def check_row(kernels: str, precision: str, device: torch.device, args: argparse.Namespace) -> dict[str, object]:
    """One table row: forward and training-step time, peak memory, finiteness."""
    torch.manual_seed(0)
    if device.type == "cuda":
        torch.cuda.reset_peak_memory_stats(device)
    batch = _inputs(device, args.height, args.width)
    with use_kernels(kernels):
        model = UCFNet(max_disp=args.max_disp, width=args.net_width).to(device)
        optimizer = torch.optim.Adam(model.parameters(), lr=1e-4)
        loss_fn = stage_loss(PretrainParams().loss_weights, args.max_disp)
        finite = {"forward": True, "loss": True, "grads": True}

        def forward() -> None:
            model.eval()
            with torch.inference_mode(), _autocast(device, precision):
                output = model(batch["left"], batch["right"])
            finite["forward"] &= bool(torch.isfinite(output["disparity"]).all()
                                      and torch.isfinite(output["uncertainty"]).all())

        def step() -> None:
            model.train()
            with _autocast(device, precision):
                loss, _ = loss_fn(model, batch)
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            finite["loss"] &= bool(torch.isfinite(loss))
            finite["grads"] &= all(bool(torch.isfinite(p.grad).all()) for p in model.parameters() if p.grad is not None)
            optimizer.step()

        forward_s = _median_seconds(forward, device, args.runs)
        step_s = _median_seconds(step, device, args.runs)
    return {"kernels": kernels, "precision": precision, "forward_s": forward_s, "step_s": step_s,
            "peak_mib": _peak_mib(device), "finite": all(finite.values()),
            "not_finite": ",".join(k for k, ok in finite.items() if not ok) or "-"}


def cpu_agreement(device: torch.device, net_width: float) -> float:
    """Largest |Δ disparity| between CPU and ``device`` for one small input, same weights, fp32."""
    torch.manual_seed(0)
    model = UCFNet(max_disp=32, width=net_width).eval()
    batch = _inputs(torch.device("cpu"), 64, 128)
    tf32 = torch.backends.cuda.matmul.allow_tf32, torch.backends.cudnn.allow_tf32
    torch.backends.cuda.matmul.allow_tf32 = torch.backends.cudnn.allow_tf32 = False
    try:
        with torch.inference_mode(), use_kernels("reference"):
            on_cpu = model(batch["left"], batch["right"])["disparity"]
            model.to(device)
            on_device = model(batch["left"].to(device), batch["right"].to(device))["disparity"].cpu()
    finally:
        torch.backends.cuda.matmul.allow_tf32, torch.backends.cudnn.allow_tf32 = tf32
    return float((on_cpu - on_device).abs().max())


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--device", default="cuda", help="cuda, cuda:N or cpu (default: cuda)")
    parser.add_argument("--height", type=int, default=256)
    parser.add_argument("--width", type=int, default=512)
    parser.add_argument("--max-disp", type=int, default=256)
    parser.add_argument("--net-width", type=float, default=1.0)
    parser.add_argument("--runs", type=int, default=3, help="timed runs after one warm-up")
    parser.add_argument("--precisions", nargs="+", choices=tuple(PRECISIONS), default=list(PRECISIONS))
    parser.add_argument("--budget-s", type=float, default=240.0, help="stop adding rows after this long")
    args = parser.parse_args(argv)
    device = resolve_device(args.device)
    name = torch.cuda.get_device_name(device) if device.type == "cuda" else "CPU"
    print(f"gpu_check on {device} ({name}), torch {torch.__version__}, {args.height}x{args.width}, "
          f"max_disp {args.max_disp}, width {args.net_width}, median of {args.runs}")
    started, rows = time.monotonic(), []
    for precision in args.precisions:
        for kernels in ("reference", "fast"):
            if time.monotonic() - started > args.budget_s:
                print(f"budget of {args.budget_s:.0f} s spent: {precision}/{kernels} and later rows skipped")
                break
            rows.append(check_row(kernels, precision, device, args))
    print(f"{'kernels':<10} {'precision':<9} {'forward s':>10} {'train step s':>13} {'peak MiB':>9}  finite")
    for row in rows:
        print(f"{row['kernels']:<10} {row['precision']:<9} {row['forward_s']:>10.3f} {row['step_s']:>13.3f} "
              f"{row['peak_mib']:>9.0f}  {'yes' if row['finite'] else 'NO: ' + row['not_finite']}")
    ok = all(row["finite"] for row in rows)
    if device.type != "cpu":
        delta = cpu_agreement(device, args.net_width)
        agree = delta <= AGREEMENT_PX
        print(f"CPU vs {device}: max |Δ disparity| {delta:.4f} px (fp32, TF32 off; allowed {AGREEMENT_PX})"
              f" {'ok' if agree else 'DISAGREE'}")
        ok &= agree
    print("gpu_check:", "passed" if ok else "FAILED")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
