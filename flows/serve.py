"""Serve the flows from this process: the ingest flow on a schedule, the pipeline and the sharded
prediction on demand (start them from the UI or with ``prefect deployment run``).

Needs a Prefect server (docs/prefect.md). From the repository root::

    PREFECT_HOME=$PWD/.prefect PREFECT_API_URL=http://127.0.0.1:4200/api python -m flows.serve --cron "*/15 * * * *"
"""

from __future__ import annotations

import argparse
from datetime import timedelta
from typing import Any

from prefect import serve

from flows.ingest import ingest_flow
from flows.pipeline import pipeline_flow
from flows.predict_shards import predict_shards_flow

DEFAULT_CRON = "*/15 * * * *"


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    when = parser.add_mutually_exclusive_group()
    when.add_argument("--cron", default=None, help=f"ingest schedule, cron syntax (default: {DEFAULT_CRON!r})")
    when.add_argument("--interval", type=float, default=None, help="ingest schedule: every N seconds instead")
    parser.add_argument("--name", default="ucfnet-ingest", help="deployment name of the scheduled ingest")
    parser.add_argument("--root", default=".", help="project root the flows work in (default: .)")
    parser.add_argument("--no-pipeline", action="store_true", help="ingest only; do not start adaptation rounds")
    parser.add_argument("--min-age", type=float, default=5.0, help="seconds an inbox file must be untouched")
    return parser.parse_args(argv)


def build_deployments(args: argparse.Namespace) -> list[Any]:
    """The three deployments ``main`` serves (ingest scheduled, the others on demand)."""
    schedule: dict[str, Any] = (
        {"interval": timedelta(seconds=args.interval)} if args.interval else {"cron": args.cron or DEFAULT_CRON}
    )
    return [
        ingest_flow.to_deployment(
            name=args.name, **schedule, tags=["ucfnet", "ingest"], concurrency_limit=1,
            parameters={"root": args.root, "run_pipeline": not args.no_pipeline, "min_age_seconds": args.min_age},
            description="Move new pairs from data/inbox into data/ingested, then start an adaptation round.",
        ),
        pipeline_flow.to_deployment(
            name="ucfnet-pipeline", tags=["ucfnet"], parameters={"root": args.root},
            description="dvc repro, one task a stage.",
        ),
        predict_shards_flow.to_deployment(
            name="ucfnet-predict-shards", tags=["ucfnet", "dask"], parameters={"root": args.root},
            description="Predict a large unlabelled set in shards on Dask.",
        ),
    ]


def main(argv: list[str] | None = None) -> None:
    """Serve until interrupted (Ctrl-C pauses the schedule)."""
    serve(*build_deployments(parse_args(argv)))


if __name__ == "__main__":
    main()
