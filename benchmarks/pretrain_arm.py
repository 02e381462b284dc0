"""One pre-training arm outside DVC, for comparing pre-training data at equal wall time.

``--scenes fixed`` trains on the written source pairs (the pretrain stage's default data),
``--scenes generated`` on fresh scenes rendered at the crop size (``pretrain.scenes: generated``),
``--scenes generated-full`` on fresh scenes rendered at the source's full size and then randomly
cropped like the fixed pairs (not a pipeline option: the arm that separates "fresh scenes" from
"rendered at the crop size"). The default-profile network and schedule (ReLU, Mish, refinement
epochs of 160 samples) are used; the checkpoint is written for ``ucfnet evaluate``; prints the
wall time.

    python benchmarks/pretrain_arm.py --scenes generated-full --epochs 6 4 1 --out arm.pt
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import Dataset

from ucfnet.config import load_params
from ucfnet.data.augment import augment_pair, random_crop
from ucfnet.data.generated import GENERATED_STREAM, GeneratedStereoDataset
from ucfnet.data.synthetic import SyntheticSpec, render_scene, scene_rng
from ucfnet.data.torch_datasets import to_chw
from ucfnet.io.checkpoints import save_checkpoint
from ucfnet.models.stereo.network import UCFNet
from ucfnet.runtime.datasets import dataset_pairs
from ucfnet.training.schedules import LoopOptions, PretrainSchedule
from ucfnet.training.stereo import pretrain, stereo_dataset


class FullSizeScenes(GeneratedStereoDataset):
    """Fresh scenes rendered at the domain's full size, then cropped like the fixed pairs."""

    def __getitem__(self, index: int) -> dict[str, torch.Tensor | str]:
        if not 0 <= index < self.n_per_epoch:
            raise IndexError(index)
        scene_index, spec = self.scene_index(index), self.spec
        scene = render_scene(scene_rng(spec.seed, self.kind, scene_index, GENERATED_STREAM), self.kind,
                             spec.height, spec.width, spec.min_disparity, spec.max_disparity, spec.grayscale)
        rng = np.random.default_rng([self.seed, self.epoch, int(index)])
        left, right, disparity = random_crop(rng, self.crop_hw, scene.left, scene.right, scene.disparity)
        if self.augment:
            left, right = augment_pair(rng, left, right, self.augmentation)
        return {"left": to_chw(left), "right": to_chw(right), "disparity": torch.from_numpy(disparity),
                "pair_id": f"generated-full-{self.kind}-{scene_index:07d}"}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", choices=("fixed", "generated", "generated-full"), required=True)
    parser.add_argument("--epochs", type=int, nargs=3, default=(6, 4, 1), metavar=("RELU", "MISH", "REFINE"))
    parser.add_argument("--params", type=Path, default=Path("params.yaml"))
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()
    params = load_params(args.params)
    section, model_params = params.pretrain, params.model
    torch.set_num_threads(params.common.num_threads or torch.get_num_threads())
    pairs = dataset_pairs(section.dataset)
    source = SyntheticSpec.from_params(params.prepare.source)
    items: Dataset
    if args.scenes == "fixed":
        items = stereo_dataset(pairs, section.crop, augment=True, seed=params.common.seed)
    else:
        kind = GeneratedStereoDataset if args.scenes == "generated" else FullSizeScenes
        items = kind(source, "source", section.crop, len(pairs), augment=True, seed=params.common.seed)
    section = section.model_copy(update={"relu_epochs": args.epochs[0], "mish_epochs": args.epochs[1],
                                         "refine_epochs": args.epochs[2]})
    model = UCFNet(max_disp=model_params.max_disp, width=model_params.width, activation="relu",
                   cascade_planes=model_params.cascade_planes, refinement=model_params.refinement)
    schedule = PretrainSchedule.from_params(section, len(pairs), refinement=model_params.refinement)
    start = time.perf_counter()
    result = pretrain(model, items, schedule, LoopOptions.from_params(params.common, section.batch_size, 10**9))
    seconds = time.perf_counter() - start
    save_checkpoint(args.out, stereo=model.cpu(), meta={"stage": "pretrain", "steps": result.global_step})
    print(f"{args.scenes}: {result.global_step} steps in {seconds / 60:.1f} min, final loss {result.final_loss:.3f}"
          f" → {args.out}")


if __name__ == "__main__":
    main()
