"""DVC stage `predict@rK`: dense disparity, σ and U_area for every target pair with round K's input model."""

from __future__ import annotations

import argparse

from ucfnet.checkpoints import load_checkpoint
from ucfnet.inference import predict_pairs
from ucfnet.jsonio import write_json
from ucfnet.ledger import prediction_metrics
from ucfnet.runtime import METRICS, round_dir, run_stage, start_stage, target_pairs


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--round", required=True, help="round name from params.yaml (r1, r2, …)")
    args = parser.parse_args()
    ctx = start_stage(f"predict@{args.round}")
    round_params = ctx.params.rounds[args.round]
    pairs = target_pairs(ctx.params)
    checkpoint = load_checkpoint(round_params.input_model, ctx.device)
    out_dir = round_dir(args.round) / "predictions"
    predict_pairs(checkpoint, pairs, out_dir, ctx.device)
    max_disp = float(checkpoint.stereo.config["max_disp"])
    write_json(METRICS / "rounds" / args.round / "predict.json", prediction_metrics(out_dir, pairs, max_disp))


if __name__ == "__main__":
    run_stage(main)
