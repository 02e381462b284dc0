"""Would test-time scales or flips of the predicting model give better labels than its plain prediction?

Issue 48 asks for labels better than the prediction they train. Two cheap candidates, scored against
ground truth on the pairs of each dataset given (pooled, every valid pixel):

* ``scale 1.25``: the pair upsampled by 1.25, its disparity brought back (÷ 1.25), and its mean with the
  plain prediction;
* ``flip LRC``: the model's own left-right check. The mirrored, swapped pair gives the right view's
  disparity. The plain prediction is kept where the two agree within 1 or 2 px. Its density and
  label D1 are printed beside U_area's best pixels at the same density (the checkpoint's area net).

Run from the project root after `dvc repro` (one thread beside other work):

    python scripts/test_time_labels.py --checkpoint runs/area_net/model.pt --dataset synthetic-target \
        --dataset middlebury-motorcycle
"""

from __future__ import annotations

import argparse

import cv2
import numpy as np
import torch

from ucfnet.data.classical_stereo import flip_columns, lrc_discrepancy
from ucfnet.data.formats import read_disparity, read_image
from ucfnet.evaluation.label_sources import best_pixels
from ucfnet.inference.predictor import predict_pair
from ucfnet.io.checkpoints import load_checkpoint
from ucfnet.metrics import disparity_metrics, valid_ground_truth
from ucfnet.pseudo_labels.filters import label_quality
from ucfnet.runtime.datasets import dataset_pairs

UPSCALE = 1.25


def _upscaled(checkpoint, left: np.ndarray, right: np.ndarray) -> np.ndarray:
    height, width = left.shape[:2]
    size = (round(width * UPSCALE), round(height * UPSCALE))
    seen = predict_pair(checkpoint, cv2.resize(left, size), cv2.resize(right, size), with_area=False).disparity
    return cv2.resize(seen, (width, height), interpolation=cv2.INTER_LINEAR) / UPSCALE


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", required=True, help="the predicting model (with an area net)")
    parser.add_argument("--dataset", required=True, action="append", help="a target with ground truth (repeat)")
    parser.add_argument("--threads", type=int, default=1, help="torch threads (default: 1)")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    checkpoint = load_checkpoint(args.checkpoint)
    for spec in args.dataset:
        maps: dict[str, list[np.ndarray]] = {"plain": [], "scaled": [], "lrc": [], "area": [], "gt": []}
        for pair in (p for p in dataset_pairs(spec) if p.has_gt):
            left, right = read_image(pair.left), read_image(pair.right)
            plain = predict_pair(checkpoint, left, right, scale=pair.scale)
            mirrored = predict_pair(checkpoint, flip_columns(right), flip_columns(left), with_area=False,
                                    scale=pair.scale)
            maps["plain"].append(plain.disparity)
            maps["area"].append(plain.area)
            maps["scaled"].append(_upscaled(checkpoint, left, right))
            maps["lrc"].append(lrc_discrepancy(plain.disparity, flip_columns(mirrored.disparity)))
            maps["gt"].append(read_disparity(pair.disparity))
        pooled = {name: np.concatenate([m.ravel() for m in values]) for name, values in maps.items()}
        gt = pooled["gt"]
        for name, disparity in (("plain", pooled["plain"]), (f"scale {UPSCALE}", pooled["scaled"]),
                                ("mean of both", (pooled["plain"] + pooled["scaled"]) / 2)):
            metrics = disparity_metrics(disparity, gt)
            print(f"{spec:24s} {name:14s} D1 {metrics['d1_all']:6.2f}  bad-2 {metrics['bad2']:6.2f}"
                  f"  EPE {metrics['epe']:5.2f}")
        valid = valid_ground_truth(gt)
        for threshold in (1.0, 2.0):
            kept = np.where(pooled["lrc"] <= threshold, pooled["plain"], 0)
            flip = label_quality(np.where(valid, kept, 0), gt)
            density = float((valid & (kept > 0)).sum() / valid.sum())
            by_area = best_pixels(np.where(valid, pooled["plain"], 0), pooled["area"], density * valid.mean())
            area = label_quality(by_area, gt)
            print(f"{spec:24s} flip LRC <= {threshold:.0f} px: density {density:.3f}, label D1"
                  f" {flip['label_d1_all']:5.2f}; U_area at that density: label D1 {area['label_d1_all']:5.2f}")


if __name__ == "__main__":
    main()
