"""DVC stage `label_sources@rK`: each label source of round K's predicting model beside its filter, at equal density."""

from __future__ import annotations

from ucfnet.evaluation.label_sources import round_label_sources
from ucfnet.io.jsonio import write_json
from ucfnet.runtime.datasets import target_pairs
from ucfnet.runtime.paths import METRICS, round_dir
from ucfnet.runtime.stage import parse_round, run_stage, start_stage


def main() -> None:
    round_name = parse_round(__doc__)
    ctx = start_stage(f"label_sources@{round_name}")
    sources = round_label_sources(round_dir(round_name) / "predictions", round_dir(round_name) / "labels",
                                  target_pairs(ctx.params), ctx.params.sgbm, round_name)
    write_json(METRICS / "rounds" / round_name / "label_sources.json", sources)


if __name__ == "__main__":
    run_stage(main)
