"""DVC stage `iterate`: the round ledger (one Parquet table) and the model downstream stages use."""

from __future__ import annotations

from ucfnet.io.atomic import atomic_copy
from ucfnet.io.jsonio import write_json
from ucfnet.pseudo_labels.ledger import RoundOutputs, build_ledger, ledger_summary, write_ledger
from ucfnet.runtime.datasets import target_pairs
from ucfnet.runtime.paths import METRICS, RUNS, round_dir
from ucfnet.runtime.stage import run_stage, start_stage


def main() -> None:
    ctx = start_stage("iterate")
    params = ctx.params
    rounds = [
        RoundOutputs(name, round_dir(name) / "labels", METRICS / "rounds" / name / "predict.json")
        for name in params.round_names
    ]
    ledger = build_ledger(rounds, target_pairs(params))
    out_dir = RUNS / "iterate"
    write_ledger(ledger, out_dir / "ledger.parquet")
    final = params.final_round
    atomic_copy(round_dir(final) / "model.pt", out_dir / "model.pt")
    write_json(METRICS / "iterate.json", {"final_round": final, "rounds": ledger_summary(ledger)})


if __name__ == "__main__":
    run_stage(main)
