"""DVC stage `filter@rK`: keep the pixels round K's filter trusts; write KITTI PNG labels and Parquet metadata.
Unrectified pairs get no label unless their spec says ``unrectified=keep``."""

from __future__ import annotations

from ucfnet.config import params_hash
from ucfnet.data.target_checks import training_pairs
from ucfnet.io.checksums import file_checksum
from ucfnet.io.jsonio import write_json
from ucfnet.pseudo_labels.store import write_round_labels
from ucfnet.runtime.datasets import target_pairs_by_spec
from ucfnet.runtime.paths import METRICS, round_dir
from ucfnet.runtime.stage import parse_round, run_stage, start_stage


def main() -> None:
    round_name = parse_round(__doc__)
    ctx = start_stage(f"filter@{round_name}")
    round_params = ctx.params.rounds[round_name]
    pairs = training_pairs(target_pairs_by_spec(ctx.params))
    labels = write_round_labels(
        round_dir(round_name) / "predictions", pairs, round_dir(round_name) / "labels",
        method=round_params.filter, threshold=round_params.threshold, round_name=round_name,
        model_checksum=file_checksum(round_params.predict_model), params_hash=params_hash(round_params),
        sgbm=ctx.params.sgbm, teacher=round_params.teacher, density=round_params.density,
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
            **({} if round_params.density is None else {"threshold": float(group["threshold"].iloc[0])}),
        }
    write_json(METRICS / "rounds" / round_name / "labels.json", summary)


if __name__ == "__main__":
    run_stage(main)
