"""Where the time of one pre-training step goes: data, forward, backward, optimiser, and by operator.

Each setting (the default profile's pre-training crop and the campaign's) runs in its own
process at the given thread count: a few warm-up steps, then the median of the timed steps per
phase (data: the campaign's sample stream; forward with the stage losses; backward; AdamW with
the gradient clip), then one step under ``torch.profiler`` whose self CPU time is summed by
operator and by kind (3D / 2D convolution forward and backward, matrix products, the rest)::

    python benchmarks/train_profile.py --json benchmarks/results/train_profile.json
    python benchmarks/train_profile.py --only campaign --threads 2

The JSON feeds the generated table of ``docs/training.md`` (``ucfnet results``). A benchmark,
not a test: on a shared machine take the medians as indicative.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
#: (crop, batch) of each setting: the default pre-training's and the campaign's
SETTINGS = {"default": ((128, 256), 2), "campaign": ((192, 384), 2)}


def _kind(name: str, shapes: list) -> str:
    dims = len(shapes[0]) if shapes and shapes[0] else 0
    if name in ("aten::mkldnn_convolution", "aten::_slow_conv2d_forward"):
        return "conv 3D forward" if dims == 5 else "conv 2D forward"
    if name in ("aten::convolution_backward", "aten::_slow_conv2d_backward"):
        return "conv 3D backward" if dims == 5 else "conv 2D backward"
    if name in ("aten::mm", "aten::addmm", "aten::bmm"):
        return "matrix products"
    if name in ("aten::copy_", "aten::cat", "aten::clone", "aten::contiguous", "aten::_to_copy"):
        return "copies and layout"
    return "elementwise, reductions and the rest"


def measure(crop: tuple[int, int], batch: int, steps: int, warmup: int) -> dict:
    """The phase medians and the per-operator profile of ``steps`` campaign steps."""
    from torch.profiler import ProfilerActivity, profile

    from ucfnet.data.campaign_stream import CampaignStream
    from ucfnet.io.checkpoints import load_checkpoint
    from ucfnet.training.campaign import CampaignConfig
    from ucfnet.training.stereo import stage_loss

    config = CampaignConfig()
    model = load_checkpoint(ROOT / config.init_checkpoint).stereo.train()
    max_disp = model.config["max_disp"]
    stream = CampaignStream(crop, float(max_disp), seed=0)
    optimizer = torch.optim.AdamW(model.parameters(), lr=1e-5)
    loss_fn = stage_loss(config.loss_weights, max_disp)
    phases: dict[str, list[float]] = {"data": [], "forward": [], "backward": [], "optimizer": []}

    def step(index: int, record: bool) -> None:
        t0 = time.perf_counter()
        data = stream.batch(index * batch, batch)
        t1 = time.perf_counter()
        loss, _ = loss_fn(model, data)
        t2 = time.perf_counter()
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        t3 = time.perf_counter()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        optimizer.step()
        t4 = time.perf_counter()
        if record:
            for name, value in zip(phases, (t1 - t0, t2 - t1, t3 - t2, t4 - t3)):
                phases[name].append(value)

    for index in range(warmup + steps):
        step(index, index >= warmup)
    with profile(activities=[ProfilerActivity.CPU], record_shapes=True) as prof:
        step(warmup + steps, False)
    by_op: Counter = Counter()
    by_kind: Counter = Counter()
    for event in prof.key_averages(group_by_input_shape=True):
        by_op[event.key] += event.self_cpu_time_total / 1e6
        by_kind[_kind(event.key, event.input_shapes)] += event.self_cpu_time_total / 1e6
    medians = {name: statistics.median(values) for name, values in phases.items()}
    total = sum(medians.values())
    return {
        "crop": list(crop), "batch": batch, "threads": torch.get_num_threads(), "steps": steps,
        "max_disp": max_disp, "width": model.config["width"],
        "median_s": {name: round(value, 4) for name, value in medians.items()},
        "step_s": round(total, 4), "samples_per_s": round(batch / total, 3),
        "profiled_s": round(sum(by_kind.values()), 4),
        "by_kind_s": {name: round(value, 4) for name, value in by_kind.most_common()},
        "top_ops_s": {name: round(value, 4) for name, value in by_op.most_common(12)},
    }


def _machine() -> str:
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as handle:
            return next(line.split(":", 1)[1].strip() for line in handle if line.startswith("model name"))
    except (OSError, StopIteration):
        return platform.processor() or platform.machine()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--only", choices=tuple(SETTINGS), help="one setting")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--steps", type=int, default=5)
    parser.add_argument("--warmup", type=int, default=2)
    parser.add_argument("--json", type=Path, default=None, help="write the results here")
    parser.add_argument("--child", nargs=3, type=int, help=argparse.SUPPRESS)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    if args.child:
        height, width, batch = args.child
        print(json.dumps(measure((height, width), batch, args.steps, args.warmup)))
        return
    results = {}
    for name, ((height, width), batch) in SETTINGS.items():
        if args.only not in (None, name):
            continue
        command = [sys.executable, __file__, "--child", str(height), str(width), str(batch),
                   "--threads", str(args.threads), "--steps", str(args.steps), "--warmup", str(args.warmup)]
        out = subprocess.run(command, check=True, capture_output=True, text=True).stdout
        results[name] = json.loads(out.strip().splitlines()[-1])
        r = results[name]
        print(f"{name}: {r['crop'][0]}x{r['crop'][1]} batch {r['batch']}, {r['threads']} thread(s): "
              f"{r['step_s']:.3f} s a step ({r['samples_per_s']} samples/s); " +
              ", ".join(f"{k} {v:.3f}" for k, v in r["median_s"].items()))
        for kind, seconds in r["by_kind_s"].items():
            print(f"    {kind:40s} {seconds:.3f} s")
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        payload = {"machine": _machine(), "torch": torch.__version__, "settings": results,
                   "command": "python benchmarks/train_profile.py --json " + str(args.json)}
        args.json.write_text(json.dumps(payload, indent=2) + "\n")


if __name__ == "__main__":
    main()
