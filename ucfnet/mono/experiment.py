"""The paper's monocular experiment: a depth network trained on stereo pseudo-labels alone.

Supervision sets for the comparison (same schedule for each, evaluated on held-out images):

* ``pseudo_label`` — labels made on the mono pairs by ``mono.filter`` (null: the final round's
  filter) from the final stereo model's predictions: for ``sgbm_area`` (the default profile) its
  disparities where its U_area < t or where SGBM passes its left-right check and agrees with it
  within 1 px; for ``area`` (``params/paper.yaml``) its disparities where U_area < t (the paper's
  "unsupervised" monocular result); for ``sgbm`` SGBM's own disparities, the stereo model playing no part;
* ``ground_truth`` — the target's ground-truth disparity (the supervised reference);
* ``dense`` — the final model's dense, unfiltered predictions (what filtering is for);
* ``pseudo_label_full``, ``dense_full`` (``mono.transductive``) — the paper's "_full" rows: the same
  labels over the held-out images too. Still no ground truth, but the network has seen the images
  it is scored on, so these rows compare with each other, and with ``ground_truth`` only as the
  paper does (labels made without ground truth against labels that are ground truth).

Beside them, ``constant`` predicts one depth everywhere, the median of the pseudo-labels' depths
(no ground truth used): the reference a trained network has to beat before any comparison of its
supervisions means anything.

Disparity becomes depth by ``f·B / d`` with each pair's calibration (metres).
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import torch
from torch import nn
from tqdm import tqdm

from ucfnet.config import SgbmParams
from ucfnet.data.formats import read_calib, read_disparity, read_image, write_kitti_disparity
from ucfnet.data.pairs import StereoPair
from ucfnet.errors import DatasetError
from ucfnet.inference.predictor import predict_pair
from ucfnet.inference.store import file_stem
from ucfnet.io.atomic import atomic_directory
from ucfnet.io.checkpoints import Checkpoint
from ucfnet.mono.depth import EigenMetricsAccumulator, disparity_to_depth
from ucfnet.mono.kinds import SUPERVISIONS, TRANSDUCTIVE
from ucfnet.pseudo_labels.filters import density_threshold, filter_uncertainty, label_from_prediction, sgbm_for

PathLike = str | os.PathLike[str]


_MILLIMETRES_PER_METRE = 1000.0


def focal_baseline_metres(pairs: Sequence[StereoPair]) -> dict[str, float]:
    """pair_id → f·B in pixel·metres, from each pair's Middlebury ``calib.txt``."""
    result = {}
    for pair in pairs:
        if pair.calib is None:
            raise DatasetError(
                f"pair {pair.pair_id} ({pair.left}) has no calib.txt; monocular depth needs the focal "
                "length and baseline (depth = f·B / d)"
            )
        calib = read_calib(pair.calib)
        scale = 1.0 / _MILLIMETRES_PER_METRE if calib.baseline_units == "mm" else 1.0
        result[pair.pair_id] = calib.focal * calib.baseline * scale
    return result


def write_supervision_sets(
    checkpoint: Checkpoint,
    pairs: Sequence[StereoPair],
    out_dir: PathLike,
    *,
    method: str,
    threshold: float,
    device: torch.device,
    sgbm: SgbmParams | None = None,
    density: float | None = None,
) -> dict[str, dict[str, Path]]:
    """Predict every pair with ``checkpoint`` and write its filtered and dense disparities as KITTI PNGs.

    Returns ``{"pseudo_label": {pair_id: png}, "dense": {pair_id: png}}``; pairs whose filtered
    label is empty are left out of ``pseudo_label`` (they carry no supervision). With ``density``
    (``pixel`` or ``area``) the threshold is the one that labels that share of all the pairs' pixels,
    pooled (:func:`density_threshold`): every prediction is then held until the threshold is known.
    """
    out_dir = Path(out_dir)
    paths: dict[str, dict[str, Path]] = {"pseudo_label": {}, "dense": {}}
    predictions = (predict_pair(checkpoint, read_image(pair.left), read_image(pair.right), device, scale=pair.scale)
                   for pair in tqdm(pairs, desc="mono supervision", unit="pair", disable=None))
    if density is not None:
        predictions = list(predictions)
        threshold = density_threshold(((p.disparity, filter_uncertainty(p, method)) for p in predictions), density)
    with atomic_directory(out_dir) as tmp:
        for name in paths:
            (tmp / name).mkdir()
        for pair, prediction in zip(pairs, predictions):
            stem = f"{file_stem(pair.pair_id)}.png"
            label = label_from_prediction(prediction, method, threshold, sgbm_for(pair, method, sgbm))
            dense = np.clip(prediction.disparity, 0, None)
            write_kitti_disparity(tmp / "dense" / stem, dense)
            paths["dense"][pair.pair_id] = out_dir / "dense" / stem
            if (label > 0).any():
                write_kitti_disparity(tmp / "pseudo_label" / stem, label)
                paths["pseudo_label"][pair.pair_id] = out_dir / "pseudo_label" / stem
    return paths


def supervision_plan(
    train_pairs: Sequence[StereoPair],
    labels: Mapping[str, Mapping[str, Path]],
    *,
    compare: bool,
    transductive: bool,
    all_pairs: Sequence[StereoPair] = (),
) -> dict[str, tuple[list[StereoPair], dict[str, Path] | None]]:
    """Supervision name → (its training pairs, their label files; None = ground truth), in training order.

    ``labels`` are :func:`write_supervision_sets`' files; a pair without a label file is left out of a
    set. The :data:`TRANSDUCTIVE` sets train on every pair of ``all_pairs`` (held-out ones included);
    ``pseudo_label_full`` comes with ``transductive``, ``dense_full`` only with ``compare`` too.
    """
    train_ids = {pair.pair_id for pair in train_pairs}
    plan: dict[str, tuple[list[StereoPair], dict[str, Path] | None]] = {}
    for name in SUPERVISIONS if compare else SUPERVISIONS[:1]:
        if name == "ground_truth":
            plan[name] = (list(train_pairs), None)
            continue
        paths = {pair_id: path for pair_id, path in labels[name].items() if pair_id in train_ids}
        plan[name] = ([pair for pair in train_pairs if pair.pair_id in paths], paths)
    if transductive:
        for name, source in TRANSDUCTIVE.items():
            if source not in plan:
                continue
            if not all_pairs:
                raise DatasetError(f"mono {name}: no pairs given to train on (the held-out ones included)")
            paths = dict(labels[source])
            plan[name] = ([pair for pair in all_pairs if pair.pair_id in paths], paths)
    return plan


class ConstantDepth(nn.Module):
    """A depth "network" that predicts ``depth`` metres at every pixel."""

    def __init__(self, depth: float) -> None:
        super().__init__()
        self.depth = float(depth)

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        return image.new_full((image.shape[0], *image.shape[-2:]), self.depth)


def median_label_depth(label_paths: Mapping[str, Path], focal_baseline: Mapping[str, float]) -> float:
    """The median depth (f·B / d) over every labelled pixel (d > 0) of the given disparity label files."""
    depths = []
    for pair_id, path in label_paths.items():
        depth = disparity_to_depth(read_disparity(path), focal_baseline[pair_id], 1.0)
        depths.append(depth[depth > 0])
    if not depths or not sum(d.size for d in depths):
        raise DatasetError("monocular constant reference: no labelled pixel in the pseudo-labels")
    return float(np.median(np.concatenate(depths)))


@torch.inference_mode()
def evaluate_mono(
    mono: nn.Module,
    pairs: Sequence[StereoPair],
    focal_baseline: Mapping[str, float],
    device: torch.device,
    max_depth: float,
) -> dict[str, float]:
    """Image-averaged Eigen metrics of ``mono`` on ``pairs`` (ground-truth disparity → depth)."""
    labelled = [pair for pair in pairs if pair.disparity is not None]
    if not labelled:
        raise DatasetError("monocular evaluation: no held-out pair has ground truth")
    mono.eval()
    accumulator = EigenMetricsAccumulator(max_depth=max_depth)
    for pair in tqdm(labelled, desc="mono evaluate", unit="pair", disable=None):
        image = torch.from_numpy(read_image(pair.left)).permute(2, 0, 1)[None].to(device)
        pred = mono(image)[0].float().cpu().numpy()
        disparity = read_disparity(pair.disparity)
        gt = disparity_to_depth(disparity, focal_baseline[pair.pair_id], 1.0)
        accumulator.add(pred, gt)
    return accumulator.result()
