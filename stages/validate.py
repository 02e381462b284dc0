"""DVC stage `validate`: the whole params.yaml checked before any other stage runs.

It tracks every key of params.yaml, so any edit re-runs it, a typo anywhere (even in a key no
stale stage reads) fails here, and DVC stops before it deletes any other stage's outputs. Every
other stage depends on its output (through ``prepare``); the output is the same for every valid
params.yaml, so a valid edit re-runs only the stages whose own params changed.
"""

from __future__ import annotations

from ucfnet.config import Params
from ucfnet.io.jsonio import write_json
from ucfnet.runtime.paths import RUNS
from ucfnet.runtime.stage import run_stage, start_stage

OUTPUT = RUNS / "validate" / "params.json"


def main() -> None:
    start_stage("validate")
    write_json(OUTPUT, {"params.yaml": "valid", "sections": sorted(Params.model_fields)})


if __name__ == "__main__":
    run_stage(main)
