"""DVC stage `filter@rK`: keep √U_pixel < t or U_area < t; write KITTI PNG labels and Parquet metadata."""

from __future__ import annotations

import argparse

from ucfnet.checkpoints import file_checksum
from ucfnet.config import params_hash
from ucfnet.jsonio import write_json
from ucfnet.labels import write_round_labels
from ucfnet.runtime import METRICS, round_dir, run_stage, start_stage, target_pairs


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--round", required=True, help="round name from params.yaml (r1, r2, …)")
    args = parser.parse_args()
    ctx = start_stage(f"filter@{args.round}")
    round_params = ctx.params.rounds[args.round]
    pairs = target_pairs(ctx.params)
    labels = write_round_labels(
        round_dir(args.round) / "predictions", pairs, round_dir(args.round) / "labels",
        method=round_params.filter, threshold=round_params.threshold, round_name=args.round,
        model_checksum=file_checksum(round_params.input_model), params_hash=params_hash(round_params),
    )
    dataset_of = {pair.pair_id: pair.dataset for pair in pairs}
    summary = {}
    for dataset, group in labels.groupby(labels["pair_id"].map(dataset_of)):
        summary[dataset] = {
            "label_density": float(group["density"].mean()),
            "label_d1_all": float(group["label_d1_all"].mean()),
            "label_epe": float(group["label_epe"].mean()),
            "overlap": float(group["overlap"].mean()),
            "usable_labels": int(group["usable"].sum()),
            "n_pairs": len(group),
        }
    write_json(METRICS / "rounds" / args.round / "labels.json", summary)


if __name__ == "__main__":
    run_stage(main)
