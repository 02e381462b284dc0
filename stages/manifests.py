"""DVC stage `manifests`: one Parquet manifest per dataset spec named in params."""

from __future__ import annotations

from ucfnet.data.prepare import write_manifests
from ucfnet.runtime.paths import DATA_ROOT
from ucfnet.runtime.stage import run_stage, start_stage


def main() -> None:
    ctx = start_stage("manifests")
    write_manifests(ctx.params, DATA_ROOT)


if __name__ == "__main__":
    run_stage(main)
