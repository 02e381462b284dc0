"""DVC stage `prepare`: the synthetic source and target domains and the real Middlebury motorcycle pair."""

from __future__ import annotations

from ucfnet.data.prepare import prepare_builtin_datasets
from ucfnet.runtime.paths import DATA_ROOT
from ucfnet.runtime.stage import run_stage, start_stage


def main() -> None:
    ctx = start_stage("prepare")
    prepare_builtin_datasets(ctx.params.prepare, DATA_ROOT)


if __name__ == "__main__":
    run_stage(main)
