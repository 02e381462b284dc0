"""Samples/s of pre-training on two cores: one process of two threads against two data-parallel
processes of one thread each (the project's gloo DDP, :mod:`ucfnet.training.distributed`), each
against one process of one thread, all in the same run::

    python benchmarks/two_cores.py --json benchmarks/results/two_cores.json
    python benchmarks/two_cores.py --crop 192 384 --steps 6

Every arm trains the shipped network on the campaign's sample stream, batch 2 per process, AdamW
with the gradient clip, glibc keeping freed memory as the stages do; the figure is the median
step time after the warm-up, in samples per second over all processes. Run it on an idle machine:
every arm needs the cores it is given.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch

from ucfnet.runtime.allocator import keep_freed_memory

ROOT = Path(__file__).resolve().parents[1]


def _worker(crop: tuple[int, int], batch: int, steps: int, warmup: int) -> dict:
    import torch.distributed as dist

    from ucfnet.data.campaign_stream import CampaignStream
    from ucfnet.io.checkpoints import load_checkpoint
    from ucfnet.training.campaign import CampaignConfig
    from ucfnet.training.stereo import stage_loss

    world = int(os.environ.get("WORLD_SIZE", "1"))
    rank = int(os.environ.get("RANK", "0"))
    if world > 1:
        dist.init_process_group("gloo")
    model = load_checkpoint(ROOT / CampaignConfig().init_checkpoint).stereo.train()
    net = torch.nn.parallel.DistributedDataParallel(model) if world > 1 else model
    max_disp = model.config["max_disp"]
    stream = CampaignStream(crop, float(max_disp), seed=0)
    optimizer = torch.optim.AdamW(model.parameters(), lr=1e-5)
    loss_fn = stage_loss(CampaignConfig().loss_weights, max_disp)
    times = []
    for step in range(warmup + steps):
        if world > 1:
            dist.barrier()
        start = time.perf_counter()
        data = stream.batch((step * world + rank) * batch, batch)
        loss, _ = loss_fn(net, data)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        optimizer.step()
        if world > 1:
            dist.barrier()
        if step >= warmup:
            times.append(time.perf_counter() - start)
    if world > 1:
        dist.destroy_process_group()
    return {"median_s": statistics.median(times), "world": world, "threads": torch.get_num_threads()}


def _arm(name: str, processes: int, threads: int, args: argparse.Namespace) -> dict:
    child = [str(Path(__file__).resolve()), "--child", "--crop", *map(str, args.crop), "--batch", str(args.batch),
             "--steps", str(args.steps), "--warmup", str(args.warmup), "--threads", str(threads)]
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "rank0.json"
        if processes == 1:
            command = [sys.executable, *child, "--out", str(out)]
        else:
            command = [sys.executable, "-m", "torch.distributed.run", "--standalone", f"--nproc-per-node={processes}",
                       *child, "--out", str(out)]
        env = {**os.environ, "OMP_NUM_THREADS": str(threads)}
        subprocess.run(command, check=True, env=env, capture_output=True, text=True)
        result = json.loads(out.read_text())
    result["samples_per_s"] = round(processes * args.batch / result["median_s"], 3)
    result["arm"] = name
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--crop", nargs=2, type=int, default=(128, 256))
    parser.add_argument("--batch", type=int, default=2, help="items a step, per process (default: 2)")
    parser.add_argument("--steps", type=int, default=6)
    parser.add_argument("--warmup", type=int, default=2)
    parser.add_argument("--threads", type=int, default=1, help=argparse.SUPPRESS)
    parser.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--out", type=Path, default=None, help=argparse.SUPPRESS)
    parser.add_argument("--json", type=Path, default=None, help="write the results here")
    args = parser.parse_args()
    if args.child:
        keep_freed_memory()  # as every stage does (ucfnet.runtime.stage)
        torch.set_num_threads(args.threads)
        result = _worker(tuple(args.crop), args.batch, args.steps, args.warmup)
        if int(os.environ.get("RANK", "0")) == 0:
            args.out.write_text(json.dumps(result))
        return
    arms = [_arm("one process, one thread", 1, 1, args), _arm("one process, two threads", 1, 2, args),
            _arm("two DDP processes, one thread each", 2, 1, args)]
    base = arms[0]["samples_per_s"]
    for arm in arms:
        arm["vs_one_thread"] = round(arm["samples_per_s"] / base, 3)
        print(f"{arm['arm']:38s} {arm['median_s']:.3f} s a step, {arm['samples_per_s']:.2f} samples/s, "
              f"{arm['vs_one_thread']:.2f}x one thread")
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"crop": list(args.crop), "batch_per_process": args.batch,
                                         "steps": args.steps, "arms": arms}, indent=2) + "\n")


if __name__ == "__main__":
    main()
