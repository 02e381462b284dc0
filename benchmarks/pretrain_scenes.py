"""Pre-training step time on fixed pairs against fresh on-the-fly scenes (``pretrain.scenes``).

Times the real pre-training loop (``ucfnet.training.stereo.pretrain``, default-profile network:
width 0.25, max_disp 64, batch 2, 128×256 crops) for ``--steps`` ReLU steps, alternately on the
fixed source pairs (generated once into a temporary folder, as the prepare stage writes them) and
on ``GeneratedStereoDataset``; prints each repeat and the medians, so the epochs of the two
settings can be matched to equal wall time on the machine at hand.

    python benchmarks/pretrain_scenes.py [--steps 12] [--repeats 3] [--threads 2]
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import torch

from ucfnet.data.generated import GeneratedStereoDataset
from ucfnet.data.specs import resolve_dataset
from ucfnet.data.synthetic import SyntheticSpec, generate_from_spec
from ucfnet.models.stereo.network import UCFNet
from ucfnet.training.schedules import LoopOptions, PretrainSchedule
from ucfnet.training.stereo import pretrain, stereo_dataset

SOURCE = SyntheticSpec(n_pairs=24, height=192, width=384, min_disparity=2.0, max_disparity=60.0, seed=1)
CROP = (128, 256)
WEIGHTS = {"stage3": 0.5, "stage2": 0.7, "stage1": 1.0, "refined": 1.0}


def seconds_per_step(items: torch.utils.data.Dataset, steps: int) -> float:
    model = UCFNet(max_disp=64, width=0.25, activation="relu", cascade_planes=(16, 12), refinement=True)
    schedule = PretrainSchedule(relu_steps=steps, mish_steps=0, refine_steps=0, lr=1e-3, refine_lr=1e-4,
                                stage_weights=WEIGHTS)
    start = time.perf_counter()
    pretrain(model, items, schedule, LoopOptions(seed=0, batch_size=2, progress=False, checkpoint_every=10**9))
    return (time.perf_counter() - start) / steps


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=12)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp) / "source"
        generate_from_spec(folder, "source", SOURCE)
        pairs = resolve_dataset(f"middlebury:{folder}", Path(tmp))
        settings = {
            "fixed": stereo_dataset(pairs, CROP, augment=True, seed=0),
            "generated": GeneratedStereoDataset(SOURCE, "source", CROP, len(pairs), augment=True, seed=0),
        }
        times: dict[str, list[float]] = {name: [] for name in settings}
        for repeat in range(args.repeats):
            for name, items in settings.items():  # alternated, so drifting machine load hits both
                times[name].append(seconds_per_step(items, args.steps))
                print(f"repeat {repeat + 1}: {name:>9} {times[name][-1]:.3f} s/step", flush=True)
    fixed, generated = (statistics.median(times[name]) for name in ("fixed", "generated"))
    print(f"median over {args.repeats} repeats of {args.steps} steps: fixed {fixed:.3f} s/step, "
          f"generated {generated:.3f} s/step (×{generated / fixed:.3f}); equal wall time: "
          f"{fixed / generated:.3f} generated steps per fixed step")


if __name__ == "__main__":
    main()
