"""Label sources side by side: what each confidence signal would label, at its own cut and at equal density.

A round's filter is one choice among several confidence signals of the same pair. To show what the
network's uncertainty buys over the classical proxy, every signal ranks the pixels it could label and
keeps its best ones, pooled over a dataset (every pixel weighs the same):

* ``sgbm``: SGBM's disparity, ranked by its left-right discrepancy (holes and unchecked pixels never
  kept), so it cannot label more than its coverage;
* ``u_area``: the network's disparity, ranked by U_area (needs the area net);
* ``u_pixel``: the network's disparity, ranked by the configured σ read-out;
* the round's own filter (``round_filter``), at its configured threshold;
* the predicting network's own disparity on the round filter's pixels (``network_on_round_filter``):
  what the labels are worth over the prediction they train, pixel for pixel; and on the pixels the
  filter leaves out (``network_off_round_filter``): the errors no label of the round reaches.

Figures come at each source's own cut (SGBM's 1 px check, U_area < 0.2: the paper's) and at two equal
densities: SGBM's own, and the round filter's. A source that cannot reach a density (SGBM beyond its
coverage) is reported with the density it reached. Only pairs with ground truth count.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from ucfnet.config import SgbmParams
from ucfnet.data.classical_stereo import DEFAULT_LRC_THRESHOLD, LRCResult, pair_sgbm
from ucfnet.data.formats import read_disparity
from ucfnet.data.pairs import StereoPair
from ucfnet.inference.store import read_prediction, read_prediction_table
from ucfnet.metrics import valid_ground_truth
from ucfnet.pseudo_labels.filters import label_quality
from ucfnet.pseudo_labels.store import read_label_table

#: the paper's best area threshold: ``u_area``'s own cut
PAPER_AREA_THRESHOLD = 0.2


@dataclass
class PooledPixels:
    """One dataset's pixels, flattened and concatenated: the inputs of every source's ranking."""

    disparity: np.ndarray
    sigma: np.ndarray
    area: np.ndarray | None
    sgbm_disparity: np.ndarray
    sgbm_discrepancy: np.ndarray
    round_label: np.ndarray
    ground_truth: np.ndarray


@dataclass
class PixelSet:
    """One pair's maps, each H×W: what :func:`pool` concatenates."""

    disparity: np.ndarray
    sigma: np.ndarray
    area: np.ndarray | None
    sgbm: LRCResult
    round_label: np.ndarray
    ground_truth: np.ndarray


def pool(pixel_sets: Iterable[PixelSet]) -> PooledPixels | None:
    """Concatenate the pairs' maps; None when there are none. U_area counts only if every pair has it."""
    sets = list(pixel_sets)
    if not sets:
        return None

    def cat(maps: Iterable[np.ndarray]) -> np.ndarray:
        return np.concatenate([np.asarray(m, dtype=np.float32).ravel() for m in maps])

    has_area = all(s.area is not None for s in sets)
    return PooledPixels(
        disparity=cat(s.disparity for s in sets), sigma=cat(s.sigma for s in sets),
        area=cat(s.area for s in sets) if has_area else None,
        sgbm_disparity=cat(s.sgbm.disparity for s in sets), sgbm_discrepancy=cat(s.sgbm.discrepancy for s in sets),
        round_label=cat(s.round_label for s in sets), ground_truth=cat(s.ground_truth for s in sets),
    )


def best_pixels(disparity: np.ndarray, score: np.ndarray, density: float) -> np.ndarray:
    """A label keeping the ``density`` share of all pixels with the lowest ``score`` (stable order;
    only pixels with a valid disparity and a finite score can be kept)."""
    disparity = np.asarray(disparity, dtype=np.float32)
    score = np.asarray(score, dtype=np.float32)
    candidates = np.flatnonzero(valid_ground_truth(disparity) & np.isfinite(score))
    count = min(round(density * disparity.size), candidates.size)
    chosen = candidates[np.argsort(score[candidates], kind="stable")[:count]]
    label = np.zeros_like(disparity)
    label[chosen] = disparity[chosen]
    return label


def _figures(label: np.ndarray, ground_truth: np.ndarray) -> dict[str, float]:
    quality = label_quality(label, ground_truth)
    return {"density": quality["density"], "label_d1_all": quality["label_d1_all"],
            "label_epe": quality["label_epe"]}


def _ranked_sources(pixels: PooledPixels) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """name → (the disparity it labels with, the score it ranks by: lower is surer)."""
    sources = {"sgbm": (pixels.sgbm_disparity, pixels.sgbm_discrepancy)}
    if pixels.area is not None:
        sources["u_area"] = (pixels.disparity, pixels.area)
    sources["u_pixel"] = (pixels.disparity, pixels.sigma)
    return sources


def compare_sources(pixels: PooledPixels) -> dict[str, dict]:
    """Every source at its own cut and at SGBM's and the round filter's densities (see the module doc)."""
    gt = pixels.ground_truth
    sgbm_label = best_pixels(pixels.sgbm_disparity, np.where(
        pixels.sgbm_discrepancy <= DEFAULT_LRC_THRESHOLD, pixels.sgbm_discrepancy, np.inf), 1.0)
    own = {"sgbm": _figures(sgbm_label, gt)}
    if pixels.area is not None:
        own["u_area"] = _figures(best_pixels(pixels.disparity, np.where(
            pixels.area < PAPER_AREA_THRESHOLD, pixels.area, np.inf), 1.0), gt)
    own["round_filter"] = _figures(pixels.round_label, gt)
    labelled = pixels.round_label > 0
    own["network_on_round_filter"] = _figures(np.where(labelled, pixels.disparity, 0.0), gt)
    own["network_off_round_filter"] = _figures(np.where(labelled, 0.0, pixels.disparity), gt)
    ranked = _ranked_sources(pixels)
    equal = {}
    for name, density in (("sgbm", own["sgbm"]["density"]), ("round_filter", own["round_filter"]["density"])):
        equal[f"at_{name}_density"] = {
            "density": density,
            **{source: _figures(best_pixels(disparity, score, density), gt)
               for source, (disparity, score) in ranked.items()},
        }
    return {"own_cut": own, **equal}


def round_label_sources(
    predictions_dir: str | os.PathLike[str], labels_dir: str | os.PathLike[str], pairs: Sequence[StereoPair],
    sgbm: SgbmParams, round_name: str = "",
) -> dict[str, dict]:
    """:func:`compare_sources` per dataset of a round: its predictions, its stored labels, SGBM run
    now on each pair with ground truth (datasets without any are left out)."""
    predictions_dir, labels_dir = Path(predictions_dir), Path(labels_dir)
    table = read_prediction_table(predictions_dir)
    npz_of = dict(zip(table["pair_id"], table["npz"]))
    labels = read_label_table(labels_dir)
    label_of = dict(zip(labels["pair_id"], labels["label_path"]))
    by_dataset: dict[str, list[PixelSet]] = {}
    with_truth = [pair for pair in pairs if pair.disparity is not None]
    for pair in tqdm(with_truth, desc=f"label sources {round_name}".strip(), unit="pair", disable=None):
        prediction = read_prediction(predictions_dir / npz_of[pair.pair_id])
        by_dataset.setdefault(pair.dataset, []).append(PixelSet(
            disparity=prediction.disparity, sigma=prediction.sigma, area=prediction.area,
            sgbm=pair_sgbm(pair, sgbm.num_disparities, sgbm.block_size),
            round_label=read_disparity(labels_dir / label_of[pair.pair_id]),
            ground_truth=read_disparity(pair.disparity),
        ))
    return {dataset: compare_sources(pool(sets)) for dataset, sets in sorted(by_dataset.items())}
