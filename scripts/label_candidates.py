"""Label rules a round could use, scored against ground truth on a finished run's predictions.

How the default's `sgbm_area` at 0.2 was chosen (docs/results.md, 2026-12-20): on round K's prediction
store (``runs/rounds/rK/predictions``), pooled per target with ground truth, every rule's density and
label D1 at U_area thresholds 0.1 … 0.5, after the equal-density comparison of round K's own labels
(``ucfnet.evaluation.label_sources``, as the ``label_sources@rK`` stage writes it):

* ``sgbm_area``: the filter of that name (network disparity where U_area < t, or SGBM passes LRC and agrees);
* ``fill``: SGBM's LRC pixels with SGBM's disparity, its holes filled by the network where U_area < t;
* ``override``: the network where U_area < t, SGBM's LRC pixels elsewhere.

Run from the project root after `dvc repro`:  python scripts/label_candidates.py r1
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from ucfnet.config import load_params
from ucfnet.data.classical_stereo import DEFAULT_LRC_THRESHOLD, pair_sgbm
from ucfnet.data.formats import read_disparity
from ucfnet.evaluation.label_sources import PixelSet, pool, round_label_sources
from ucfnet.inference.store import read_prediction, read_prediction_table
from ucfnet.pseudo_labels.filters import keep_below, label_quality, sgbm_area_mask, sgbm_lrc_mask
from ucfnet.runtime.datasets import target_pairs
from ucfnet.runtime.paths import round_dir

THRESHOLDS = (0.1, 0.2, 0.3, 0.4, 0.5)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("round", help="the round whose predictions to score, e.g. r1")
    args = parser.parse_args()
    params = load_params("params.yaml")
    store = round_dir(args.round) / "predictions"
    pairs = target_pairs(params)
    sources = round_label_sources(store, round_dir(args.round) / "labels", pairs, params.sgbm, args.round)
    table = read_prediction_table(store)
    npz_of = dict(zip(table["pair_id"], table["npz"]))
    by_dataset: dict[str, list[PixelSet]] = {}
    for pair in pairs:
        if pair.disparity is None:
            continue
        prediction = read_prediction(store / npz_of[pair.pair_id])
        sgbm = pair_sgbm(pair, params.sgbm.num_disparities, params.sgbm.block_size)
        sgbm_label = np.where(sgbm_lrc_mask(sgbm.disparity, sgbm.discrepancy, DEFAULT_LRC_THRESHOLD), sgbm.disparity, 0)
        by_dataset.setdefault(pair.dataset, []).append(PixelSet(  # SGBM's labels stand in for the round's
            prediction.disparity, prediction.sigma, prediction.area, sgbm, sgbm_label, read_disparity(pair.disparity)))
    for dataset, sets in sorted(by_dataset.items()):
        pixels = pool(sets)
        print(dataset, json.dumps(sources[dataset]))
        lrc = sgbm_lrc_mask(pixels.sgbm_disparity, pixels.sgbm_discrepancy, DEFAULT_LRC_THRESHOLD)
        for threshold in THRESHOLDS:
            sure = keep_below(pixels.disparity, pixels.area, threshold)
            rules = {
                "sgbm_area": np.where(sgbm_area_mask(pixels.disparity, pixels.area, pixels.sgbm_disparity,
                                                     pixels.sgbm_discrepancy, threshold), pixels.disparity, 0),
                "fill": np.where(lrc, pixels.sgbm_disparity, np.where(sure, pixels.disparity, 0)),
                "override": np.where(sure, pixels.disparity, np.where(lrc, pixels.sgbm_disparity, 0)),
            }
            for name, label in rules.items():
                quality = label_quality(label, pixels.ground_truth)
                print(f"  t={threshold} {name:10s} density {100 * quality['density']:.1f} %"
                      f"  label D1 {quality['label_d1_all']:.2f} %  EPE {quality['label_epe']:.2f} px")


if __name__ == "__main__":
    main()
