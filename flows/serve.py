"""Serve the deployments of ``prefect.yaml`` from this process: the ingest flow on its schedule, the
pipeline and the sharded prediction on demand (start them from the UI or ``prefect deployment run``).

``prefect.yaml`` is the one definition of the deployments (names, entrypoints, tags, parameters,
schedules, concurrency, triggers); ``prefect deploy --all`` reads the same file for a work pool. The
pipeline deployment's trigger starts it when an ingest emits ``ucfnet.ingest.pairs-added``. The flags
below override the scheduled deployment's schedule and a few parameters for this process only.

Needs a Prefect server (docs/prefect.md). From the repository root::

    PREFECT_HOME=$PWD/.prefect PREFECT_API_URL=http://127.0.0.1:4200/api python -m flows.serve --cron "*/15 * * * *"
"""

from __future__ import annotations

import argparse
import importlib
from datetime import timedelta
from pathlib import Path
from typing import Any

import yaml
from prefect import serve
from prefect.events import DeploymentTriggerTypes
from pydantic import TypeAdapter

from flows.api_server import api_session
from flows.cli_args import cron, existing_file, ingest_root, non_negative_float, positive_float
from flows.cli_errors import check_params, run_with_one_line_errors

PREFECT_YAML = Path(__file__).resolve().parents[1] / "prefect.yaml"

#: validates a ``triggers:`` entry of prefect.yaml as ``prefect deploy`` does (``type`` defaults to event)
TRIGGER = TypeAdapter(DeploymentTriggerTypes)


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    """The command line; a wrong value is one argparse error (exit 2), before any server starts."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0].replace("\n", " "))
    when = parser.add_mutually_exclusive_group()
    when.add_argument("--cron", type=cron, default=None, help="schedule of the scheduled deployment, cron syntax"
                      " (default: prefect.yaml's)")
    when.add_argument("--interval", type=positive_float, default=None, help="schedule: every N seconds instead")
    parser.add_argument("--root", type=ingest_root, default=None,
                        help="project root the flows work in, a folder with a dvc.yaml or a data/inbox"
                             " (default: prefect.yaml's)")
    parser.add_argument("--no-pipeline", action="store_true", help="ingest only; do not start adaptation rounds"
                        " (neither from the ingest nor by the pipeline's trigger)")
    parser.add_argument("--min-age", type=non_negative_float, default=None,
                        help="seconds an inbox file must be untouched (0 or more)")
    parser.add_argument("--spec", type=existing_file, default=PREFECT_YAML,
                        help="the deployments file (prefect.yaml)")
    return parser.parse_args(argv)


def _flow(entrypoint: str) -> Any:
    """The flow object of an entrypoint ``flows/ingest.py:ingest_flow``."""
    path, name = entrypoint.split(":")
    return getattr(importlib.import_module(Path(path).with_suffix("").as_posix().replace("/", ".")), name)


def _schedule(spec: dict[str, Any], args: argparse.Namespace) -> dict[str, Any]:
    if args.interval:
        return {"interval": timedelta(seconds=args.interval)}
    if args.cron:
        return {"cron": args.cron}
    schedule = spec["schedules"][0]
    return {"cron": schedule["cron"]} if "cron" in schedule else {"interval": timedelta(seconds=schedule["interval"])}


def triggers(spec: dict[str, Any]) -> list[Any]:
    """The deployment's ``triggers:`` as Prefect trigger objects, named as ``prefect deploy`` names
    unnamed ones (``<deployment>__automation_<i>``)."""
    return [TRIGGER.validate_python({"name": f"{spec['name']}__automation_{i}", **entry})
            for i, entry in enumerate(spec.get("triggers") or [], start=1)]


def build_deployments(args: argparse.Namespace) -> list[Any]:
    """Every deployment of the spec file, with the command line's overrides applied."""
    specs = yaml.safe_load(args.spec.read_text(encoding="utf-8"))["deployments"]
    deployments = []
    for spec in specs:
        flow = _flow(spec["entrypoint"])
        parameters = dict(spec.get("parameters") or {})
        accepted = flow.parameters.properties
        if args.root is not None:
            parameters["root"] = args.root
        if args.no_pipeline and "run_pipeline" in accepted:
            parameters["run_pipeline"] = False
        if args.min_age is not None and "min_age_seconds" in accepted:
            parameters["min_age_seconds"] = args.min_age
        extra = _schedule(spec, args) if spec.get("schedules") else {}
        if spec.get("concurrency_limit") is not None:
            extra["concurrency_limit"] = spec["concurrency_limit"]
        if not args.no_pipeline:
            extra["triggers"] = triggers(spec)
        deployments.append(flow.to_deployment(
            name=spec["name"], description=spec.get("description"), tags=spec.get("tags"),
            parameters=parameters, **extra,
        ))
    return deployments


def main(argv: list[str] | None = None) -> None:
    """Serve until interrupted (Ctrl-C pauses the schedule)."""
    args = parse_args(argv)

    def run() -> None:
        if args.root is not None:
            check_params(args.root)
        deployments = build_deployments(args)
        with api_session():
            serve(*deployments)

    run_with_one_line_errors("serve.py", run)


if __name__ == "__main__":
    main()
