"""Score one checkpoint on one labelled dataset: pooled EPE, D1, bad-1/2/3 and per-pair rows.

Metrics are pooled over the pixels of all images of a dataset (see :mod:`ucfnet.metrics`).
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from ucfnet.data.formats import read_disparity, read_image, read_occlusion_mask
from ucfnet.data.pairs import StereoPair, nonoccluded_mask_path
from ucfnet.data.specs import resolve_dataset
from ucfnet.data.target_checks import check_disparity_range
from ucfnet.errors import DatasetError, InputFileError
from ucfnet.evaluation.report import METRIC_LABELS, Table, markdown_table
from ucfnet.headline import headline_metric
from ucfnet.inference.predictor import predict_pair
from ucfnet.io.atomic import atomic_write_text
from ucfnet.io.checkpoints import Checkpoint, load_checkpoint
from ucfnet.io.jsonio import json_safe
from ucfnet.metrics import ErrorCounts, error_counts, valid_ground_truth
from ucfnet.runtime.devices import resolve_device

METRIC_KEYS = ("epe", "d1_all", "bad1", "bad2", "bad3")

#: called once per evaluated pair with (pair, left image, right image, prediction, gt, valid mask)
PredictionHook = Callable[[StereoPair, np.ndarray, np.ndarray, Any, np.ndarray, np.ndarray], None]


@dataclass
class EvaluationResult:
    """Pooled metrics of one checkpoint on one dataset, with one row of metrics per pair."""

    checkpoint: str
    dataset: str
    counts: ErrorCounts
    pairs: list[dict[str, Any]] = field(default_factory=list)
    non_occluded: bool = False
    #: set when ground truth at or beyond the network's max_disp was left out (not the benchmarks' protocol)
    max_disp: float | None = None

    @property
    def protocol(self) -> str:
        """Which ground-truth pixels were scored, in words (every table states it)."""
        pixels = "non-occluded" if self.non_occluded else "all"
        return f"{pixels} valid ground truth" + (f" below {self.max_disp:g} px" if self.max_disp else "")

    @property
    def metrics(self) -> dict[str, float]:
        return self.counts.as_metrics()

    @property
    def epe(self) -> float:
        return self.metrics["epe"]

    @property
    def d1_all(self) -> float:
        return self.metrics["d1_all"]

    @property
    def bad1(self) -> float:
        return self.metrics["bad1"]

    @property
    def bad2(self) -> float:
        return self.metrics["bad2"]

    @property
    def bad3(self) -> float:
        return self.metrics["bad3"]

    @property
    def n_pairs(self) -> int:
        return len(self.pairs)

    @property
    def headline_metric(self) -> str:
        return headline_metric(self.dataset)

    @property
    def headline(self) -> float:
        return self.metrics[self.headline_metric]

    def summary(self) -> dict[str, float | int]:
        """The pooled numbers only: epe, d1_all, bad1, bad2, bad3 (percent), n_pairs, n_pixels."""
        metrics = self.metrics
        return {**{k: metrics[k] for k in METRIC_KEYS}, "n_pairs": self.n_pairs,
                "n_pixels": int(metrics["n_pixels"])}

    def to_dict(self) -> dict[str, Any]:
        """Everything the ``ucfnet evaluate --json`` file holds (NaN becomes null)."""
        return json_safe({
            **self.summary(),
            "headline_metric": self.headline_metric,
            "headline": self.headline,
            "checkpoint": self.checkpoint,
            "dataset": self.dataset,
            "non_occluded": self.non_occluded,
            "max_disp": self.max_disp,
            "protocol": self.protocol,
            "pairs": self.pairs,
        })

    def to_json(self, path: str | os.PathLike[str]) -> Path:
        """Write :meth:`to_dict` as indented JSON, atomically."""
        path = Path(path)
        atomic_write_text(path, json.dumps(self.to_dict(), indent=2) + "\n")
        return path


def format_metrics_table(results: EvaluationResult | Sequence[EvaluationResult]) -> str:
    """A markdown table (also readable in a terminal) of pooled metrics, one row per result."""
    if isinstance(results, EvaluationResult):
        results = [results]
    table = Table(
        "Evaluation",
        ["Dataset", "Checkpoint", "Headline", *(METRIC_LABELS[k] for k in METRIC_KEYS), "Pairs", "Scored"],
        [
            [r.dataset, Path(r.checkpoint).name, METRIC_LABELS[r.headline_metric],
             *(r.metrics[k] for k in METRIC_KEYS), r.n_pairs, r.protocol]
            for r in results
        ],
    )
    return markdown_table(table, digits=3)


def pairs_with_ground_truth(spec: str, data_root: str | os.PathLike[str]) -> list[StereoPair]:
    """The pairs of ``spec`` that carry ground truth; a dataset with none raises DatasetError."""
    pairs = resolve_dataset(spec, Path(data_root))
    labelled = [p for p in pairs if p.has_gt]
    if not labelled:
        raise DatasetError(
            f"dataset {spec!r} has no ground-truth disparity ({len(pairs)} pair(s), none with GT); "
            "evaluation needs a labelled layout such as middlebury:DIR with disp0GT.pfm or kitti2015:DIR"
        )
    return labelled


def non_occluded_mask(pair: StereoPair) -> np.ndarray:
    """Mask of pixels visible in both views, from the dataset's own files.

    Middlebury/ETH3D layouts: ``mask0nocc.png`` beside the images; KITTI: the valid pixels of
    ``disp_noc_0`` (2015) / ``disp_noc`` (2012) beside ``disp_occ_0`` / ``disp_occ``.
    """
    mask_path = nonoccluded_mask_path(pair)
    if mask_path is not None:
        return read_occlusion_mask(mask_path)
    gt = pair.disparity
    if gt is not None and gt.parent.name.startswith("disp_occ"):
        noc = gt.parent.with_name(gt.parent.name.replace("disp_occ", "disp_noc")) / gt.name
        if noc.is_file():
            return valid_ground_truth(read_disparity(noc))
    raise DatasetError(
        f"pair {pair.left}: no non-occlusion mask found (expected mask0nocc.png beside the images or a "
        "KITTI disp_noc folder); evaluate all pixels instead (non_occluded=False)"
    )


def _max_disp(checkpoint: Checkpoint) -> float | None:
    config = getattr(checkpoint.stereo, "config", {}) or {}
    value = config.get("max_disp")
    return float(value) if value is not None else None


def evaluate_pairs(
    checkpoint: Checkpoint,
    pairs: Sequence[StereoPair],
    device: torch.device,
    dataset: str,
    non_occluded: bool = False,
    on_prediction: PredictionHook | None = None,
    *,
    exclude_beyond_max_disp: bool = False,
    with_area: bool = True,
) -> EvaluationResult:
    """Predict every pair with ``checkpoint`` and pool its errors against the ground truth.

    Every valid ground-truth pixel is scored, as the benchmarks' own protocols do; with
    ``exclude_beyond_max_disp`` ground truth at or beyond the network's ``max_disp`` is left out
    (errors on a subset, not comparable to published figures). ``on_prediction`` lets the caller
    reuse each prediction (curves, figures); ``with_area=False`` skips the area net where the
    caller does not use U_area (the errors do not depend on it). Each pair is predicted at its
    dataset's scale (``SPEC?scale=S``) and scored against the ground truth at the resolution it
    was given.
    """
    max_disp = _max_disp(checkpoint) if exclude_beyond_max_disp else None
    total = ErrorCounts()
    rows = []
    for pair in tqdm(pairs, desc=f"evaluate {dataset}", unit="pair", disable=None):
        if pair.disparity is None:
            raise DatasetError(f"pair {pair.left} of {dataset!r} has no ground truth to evaluate against")
        left, right = read_image(pair.left), read_image(pair.right)
        gt = read_disparity(pair.disparity)
        if gt.shape != left.shape[:2]:
            raise InputFileError(
                f"{pair.disparity}: ground truth is {gt.shape[1]}x{gt.shape[0]}, the image {pair.left} is "
                f"{left.shape[1]}x{left.shape[0]} (expected the same size)"
            )
        mask = non_occluded_mask(pair) if non_occluded else None
        prediction = predict_pair(checkpoint, left, right, device, with_area=with_area, scale=pair.scale)
        # The network's range at the pair's scale, in the ground truth's pixels.
        pair_max_disp = None if max_disp is None else max_disp / pair.scale
        counts = error_counts(prediction.disparity, gt, pair_max_disp, mask)
        total = total.add(counts)
        rows.append({"pair_id": pair.pair_id, "left": str(pair.left), **counts.as_metrics()})
        if on_prediction is not None:
            valid = valid_ground_truth(gt, pair_max_disp)
            if mask is not None:
                valid &= mask
            on_prediction(pair, left, right, prediction, gt, valid)
    path = checkpoint.path if checkpoint.path is not None else ""
    return EvaluationResult(str(path), dataset, total, rows, non_occluded, max_disp)


def evaluate_checkpoint(
    checkpoint_path: str | os.PathLike[str],
    spec: str,
    data_root: str | os.PathLike[str],
    device: str | torch.device = "auto",
    non_occluded: bool = False,
    exclude_beyond_max_disp: bool = False,
    check_range: bool = False,
) -> EvaluationResult:
    """Evaluate one checkpoint on one labelled dataset spec (``middlebury:DIR``, ``kitti2015:DIR``…,
    ``?scale=S`` to predict it at scale S).

    Returns pooled EPE, D1_all, bad-1/2/3 (percent) and per-pair rows; a dataset without ground
    truth raises :class:`DatasetError`. ``check_range`` first refuses a dataset whose disparities
    exceed the network's ``max_disp`` at its scale (:mod:`ucfnet.data.target_checks`).
    """
    torch_device = resolve_device(device) if isinstance(device, str) else device
    pairs = pairs_with_ground_truth(spec, data_root)
    checkpoint = load_checkpoint(checkpoint_path, torch_device)
    if check_range:
        check_disparity_range(spec, pairs, float(checkpoint.stereo.config["max_disp"]))
    return evaluate_pairs(checkpoint, pairs, torch_device, spec, non_occluded,
                          exclude_beyond_max_disp=exclude_beyond_max_disp)
