"""A/B of single fast paths of the training step, interleaved step by step in one process.

Each fast path of ``ucfnet/models/ops`` named below is swapped for the stock op it replaces on
alternate steps of the default profile's pre-training step (crop, batch, max_disp and width from
``params.yaml``), so the load of a shared machine falls on both sides alike; separate processes
measured minutes apart differ by more than these paths are worth here. Prints the median step
time of each side and their ratio::

    python benchmarks/fast_path_ab.py --steps 12            # every path, Mish and ReLU phases
    python benchmarks/fast_path_ab.py --only mish --threads 2

Paths: ``mish`` (``norm_act.mish``, the one-exp Mish node, against ``F.mish``) and ``pointwise``
(the 1×1×1 convolution as a matrix product, against oneDNN's convolution).
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable
from pathlib import Path

import torch
import torch.nn.functional as F

from ucfnet.config import load_params
from ucfnet.models.ops import conv3d as conv3d_module
from ucfnet.models.stereo import layers
from ucfnet.models.stereo.network import UCFNet
from ucfnet.runtime.allocator import keep_freed_memory
from ucfnet.training.stereo import stage_loss

PARAMS = Path(__file__).resolve().parents[1] / "params.yaml"

#: path name → (module, attribute, stock replacement)
PATHS: dict[str, tuple[object, str, Callable[..., object]]] = {
    "mish": (layers, "mish", lambda x: F.mish(x)),
    "pointwise": (conv3d_module, "_pointwise", lambda *args: False),
}


def _step_timer(activation: str) -> Callable[[], float]:
    params = load_params(PARAMS)
    height, width = params.pretrain.crop
    batch = params.pretrain.batch_size
    torch.manual_seed(0)
    model = UCFNet(max_disp=params.model.max_disp, width=params.model.width, activation=activation).train()
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-3)
    loss_fn = stage_loss(params.pretrain.loss_weights, params.model.max_disp)
    left = torch.rand(batch, 3, height, width)
    sample = {"left": left, "right": torch.roll(left, -8, -1), "disparity": torch.full((batch, height, width), 8.0)}

    def step() -> float:
        start = time.perf_counter()
        loss, _ = loss_fn(model, sample)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        return time.perf_counter() - start

    return step


def compare(path: str, activation: str, steps: int, warmup: int) -> tuple[float, float]:
    """Median step time with the fast path and with its stock op, alternating step by step."""
    module, name, stock = PATHS[path]
    fast = getattr(module, name)
    step = _step_timer(activation)
    times: dict[str, list[float]] = {"fast": [], "stock": []}
    try:
        for index in range(warmup + steps):
            for side, function in (("fast", fast), ("stock", stock)):
                setattr(module, name, function)
                elapsed = step()
                if index >= warmup:
                    times[side].append(elapsed)
    finally:
        setattr(module, name, fast)
    return statistics.median(times["fast"]), statistics.median(times["stock"])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=12, help="measured steps per side")
    parser.add_argument("--warmup", type=int, default=2)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--only", choices=tuple(PATHS), help="one path")
    args = parser.parse_args()
    keep_freed_memory()
    torch.set_num_threads(args.threads)
    for path in (args.only,) if args.only else tuple(PATHS):
        for activation in ("mish", "relu"):
            fast, stock = compare(path, activation, args.steps, args.warmup)
            print(f"{path:9s} {activation} phase, {args.threads} thread(s): fast {fast:.3f} s/step, "
                  f"stock {stock:.3f} s/step, stock/fast {stock / fast:.3f} ({args.steps} steps each, interleaved)")


if __name__ == "__main__":
    main()
