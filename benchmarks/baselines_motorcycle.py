"""SGBM + left-right check on the Middlebury motorcycle pair (scikit-image's copy, 500×741).

Reproduces the reference figures of the pseudo-label baselines (issue 4): density of SGBM and of
SGBM + LRC (1 px), their bad-2 on kept pixels, and dense bad-2 with holes counted as 0; then the
sparsification AUC of the LRC discrepancy, and a few SGBM variants to show what the defaults buy.
With ``--checkpoint`` the same figures for a ucfnet checkpoint: its LRC, σ and U_area.

    python benchmarks/baselines_motorcycle.py [--sweep] [--checkpoint runs/area_net/model.pt] [--json out.json]
"""

from __future__ import annotations

import argparse
import itertools
import json
import time
from pathlib import Path

import cv2
import numpy as np
from skimage import data
from tqdm import tqdm

from ucfnet.data.classical_stereo import lrc_mask, sgbm_disparity
from ucfnet.evaluation.baselines import network_lrc
from ucfnet.evaluation.sparsification import oracle_curve, sparsification_curve
from ucfnet.inference.predictor import predict_pair
from ucfnet.io.atomic import atomic_write_text
from ucfnet.io.checkpoints import load_checkpoint
from ucfnet.metrics import disparity_metrics, valid_ground_truth
from ucfnet.runtime.devices import resolve_device

REFERENCE = {"sgbm_density": 87.0, "sgbm_bad2": 7.6, "lrc_density": 80.0, "lrc_bad2": 6.5, "dense_bad2": 19.3}

VARIANTS = {
    "defaults (colour, P=8/32·3·b², uniqueness 0, no speckle filter, HH)": {},
    "mode SGBM (single pass, 5 directions)": {"mode": "sgbm"},
    "uniqueness 10": {"uniqueness_ratio": 10},
    "speckle window 100, range 2": {"speckle_window_size": 100},
    "grey input (P=8/32·b²)": {"grey": True},
}


def load_motorcycle() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Left, right (float32 RGB in [0, 1]) and ground truth (invalid inf → 0)."""
    left, right, disparity = data.stereo_motorcycle()
    gt = np.where(np.isfinite(disparity), disparity, 0).astype(np.float32)
    return left.astype(np.float32) / 255, right.astype(np.float32) / 255, gt


def kept_figures(disparity: np.ndarray, keep: np.ndarray, gt: np.ndarray) -> tuple[float, float]:
    """(density in percent of all pixels, bad-2 in percent over kept pixels with valid GT)."""
    return 100.0 * float(keep.mean()), disparity_metrics(disparity, gt, mask=keep)["bad2"]


def sgbm_figures(left: np.ndarray, right: np.ndarray, gt: np.ndarray, grey: bool = False, **kwargs) -> dict:
    if grey:
        left, right = (cv2.cvtColor(image, cv2.COLOR_RGB2GRAY) for image in (left, right))
    start = time.perf_counter()
    result = sgbm_disparity(left, right, num_disparities=64, block_size=5, **kwargs)
    seconds = time.perf_counter() - start
    has = result.disparity > 0
    lrc = has & lrc_mask(result.discrepancy, 1.0)
    sgbm_density, sgbm_bad2 = kept_figures(result.disparity, has, gt)
    lrc_density, lrc_bad2 = kept_figures(result.disparity, lrc, gt)
    # pixels SGBM could not match rank as most uncertain
    ranked = np.where(has, result.discrepancy, np.inf)
    return {
        "sgbm_density": sgbm_density, "sgbm_bad2": sgbm_bad2, "lrc_density": lrc_density, "lrc_bad2": lrc_bad2,
        "dense_bad2": disparity_metrics(result.disparity, gt)["bad2"],
        "lrc_auc_bad2": sparsification_curve(result.disparity, gt, ranked, "bad2").auc,
        "oracle_auc_bad2": oracle_curve(result.disparity, gt, metric="bad2").auc,
        "seconds_both_views": seconds,
    }


def reference_gap(row: dict) -> float:
    """Sum of absolute differences (percentage points) to the five reference figures."""
    return sum(abs(row[key] - value) for key, value in REFERENCE.items())


def sweep(left: np.ndarray, right: np.ndarray, gt: np.ndarray, top: int = 10) -> list[dict]:
    """The tuning grid behind the defaults, best ``top`` settings by :func:`reference_gap`."""
    # pre_filter_cap 0 is OpenCV's default
    grid = itertools.product((False, True), (1, 3), (0, 5, 10), (0, 100), (0, 63), ("sgbm", "hh"))
    rows = []
    for grey, p_channels, uniqueness, speckle, cap, mode in tqdm(list(grid), desc="sweep", disable=None):
        kwargs = {"uniqueness_ratio": uniqueness, "speckle_window_size": speckle, "pre_filter_cap": cap,
                  "mode": mode, "p1": 8 * p_channels * 25, "p2": 32 * p_channels * 25}
        row = sgbm_figures(left, right, gt, grey=grey, **kwargs)
        rows.append({"grey": grey, "p_channels": p_channels, **kwargs, **row, "gap": reference_gap(row)})
    return sorted(rows, key=lambda row: row["gap"])[:top]


def checkpoint_figures(path: Path, left: np.ndarray, right: np.ndarray, gt: np.ndarray, device: str) -> dict:
    torch_device = resolve_device(device)
    checkpoint = load_checkpoint(path, torch_device)
    prediction = predict_pair(checkpoint, left, right, torch_device)
    lrc = network_lrc(checkpoint, left, right, torch_device)
    figures = {"dense_bad2": disparity_metrics(prediction.disparity, gt)["bad2"]}
    maps = {"sigma": prediction.sigma, "lrc": lrc.discrepancy}
    if prediction.area is not None:
        maps["area"] = prediction.area
    for name, uncertainty in maps.items():
        figures[f"{name}_auc_bad2"] = sparsification_curve(prediction.disparity, gt, uncertainty, "bad2").auc
    figures["oracle_auc_bad2"] = oracle_curve(prediction.disparity, gt, metric="bad2").auc
    figures["lrc_density"], figures["lrc_bad2"] = kept_figures(lrc.disparity, lrc_mask(lrc.discrepancy), gt)
    return figures


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--checkpoint", type=Path, help="also measure a ucfnet checkpoint")
    parser.add_argument("--device", default="auto")
    parser.add_argument("--json", type=Path, help="write the figures as JSON here")
    parser.add_argument("--sweep", action="store_true", help="also run the tuning grid (96 settings, about a minute)")
    args = parser.parse_args()

    left, right, gt = load_motorcycle()
    print(f"motorcycle {gt.shape[0]}x{gt.shape[1]}, valid GT {100 * valid_ground_truth(gt).mean():.1f} %")
    results = {"reference": REFERENCE, "variants": {}}
    header = f"{'SGBM variant':<68} {'SGBM %':>7} {'bad-2':>6} {'LRC %':>6} {'bad-2':>6} {'dense':>6} {'AUC':>6}"
    print(header)
    print(f"{'reference (issue 4)':<68} {REFERENCE['sgbm_density']:7.1f} {REFERENCE['sgbm_bad2']:6.2f}"
          f" {REFERENCE['lrc_density']:6.1f} {REFERENCE['lrc_bad2']:6.2f} {REFERENCE['dense_bad2']:6.2f}")
    for name, kwargs in VARIANTS.items():
        row = sgbm_figures(left, right, gt, **kwargs)
        results["variants"][name] = row
        print(f"{name:<68} {row['sgbm_density']:7.1f} {row['sgbm_bad2']:6.2f} {row['lrc_density']:6.1f}"
              f" {row['lrc_bad2']:6.2f} {row['dense_bad2']:6.2f} {row['lrc_auc_bad2']:6.2f}")
    defaults = next(iter(results["variants"].values()))
    print(f"oracle bad-2 AUC for the SGBM disparity: {defaults['oracle_auc_bad2']:.2f}")
    if args.sweep:
        results["sweep"] = sweep(left, right, gt)
        for row in results["sweep"]:
            print(f"gap {row['gap']:5.2f}  grey={row['grey']!s:5} P×{row['p_channels']}"
                  f" uniq={row['uniqueness_ratio']:<2}"
                  f" speckle={row['speckle_window_size']:<3} cap={row['pre_filter_cap']:<2} {row['mode']:<4}:"
                  f" {row['sgbm_density']:.1f} {row['sgbm_bad2']:.2f} {row['lrc_density']:.1f}"
                  f" {row['lrc_bad2']:.2f} {row['dense_bad2']:.2f}")
    if args.checkpoint is not None:
        results["checkpoint"] = checkpoint_figures(args.checkpoint, left, right, gt, args.device)
        print("checkpoint:", json.dumps(results["checkpoint"], indent=1))
    if args.json is not None:
        atomic_write_text(args.json, json.dumps(results, indent=1) + "\n")


if __name__ == "__main__":
    main()
