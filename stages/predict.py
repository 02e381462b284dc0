"""DVC stage `predict@rK`: dense disparity, σ and U_area for every target pair with round K's predict_model,
after checking that every target's disparity range fits the model's max_disp at its scale."""

from __future__ import annotations

from ucfnet.data.target_checks import check_disparity_ranges
from ucfnet.inference.predictor import predict_pairs
from ucfnet.io.checkpoints import load_checkpoint
from ucfnet.io.jsonio import write_json
from ucfnet.pseudo_labels.ledger import TARGETS_KEY, prediction_metrics, target_scales
from ucfnet.runtime.datasets import target_pairs, target_pairs_by_spec
from ucfnet.runtime.paths import METRICS, round_dir
from ucfnet.runtime.precision import set_precision
from ucfnet.runtime.stage import parse_round, run_stage, start_stage


def main() -> None:
    round_name = parse_round(__doc__)
    ctx = start_stage(f"predict@{round_name}")
    round_params = ctx.params.rounds[round_name]
    set_precision(ctx.params.inference.precision)
    pairs_by_spec = target_pairs_by_spec(ctx.params)
    pairs = target_pairs(ctx.params)
    checkpoint = load_checkpoint(round_params.predict_model, ctx.device)
    check_disparity_ranges(pairs_by_spec, float(checkpoint.stereo.config["max_disp"]))
    out_dir = round_dir(round_name) / "predictions"
    predict_pairs(checkpoint, pairs, out_dir, ctx.device, reuse_from=out_dir)  # only new pairs, same model
    # Round metrics follow evaluate's protocol: every valid ground-truth pixel unless told otherwise.
    max_disp = float(checkpoint.stereo.config["max_disp"]) if ctx.params.evaluate.exclude_beyond_max_disp else None
    # beside each labelled dataset's metrics, every target's scale (the one ?scale=auto chose)
    write_json(METRICS / "rounds" / round_name / "predict.json",
               {**prediction_metrics(out_dir, pairs, max_disp), TARGETS_KEY: target_scales(pairs_by_spec)})


if __name__ == "__main__":
    run_stage(main)
