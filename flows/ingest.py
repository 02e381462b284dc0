"""The ingest flow: move new unlabelled pairs from the inbox into ``data/ingested``, then adapt.

The steps (recover, scan, validate, commit, quarantine) are :mod:`ucfnet.ingest`; this flow runs
each as a Prefect task, publishes a summary artifact and, when pairs were accepted, starts a new
adaptation through the pipeline flow. The pipeline sees the pairs once ``pairs:data/ingested``
is one of the ``targets`` in params.yaml. Deployed on a schedule by ``flows/serve.py`` or
``prefect deploy`` (prefect.yaml); run once with::

    python -m flows.ingest --root .
"""

from __future__ import annotations

import argparse
import functools
from collections.abc import Callable
from typing import Any

from prefect import Task, flow, get_run_logger, task
from prefect.artifacts import create_markdown_artifact
from prefect.cache_policies import NO_CACHE

from flows.api_server import api_session
from flows.dvc_stages import stale_stages
from flows.pipeline import pipeline_flow
from ucfnet import ingest
from ucfnet.evaluation.report import Table, markdown_table

SUMMARY_KEY = "ucfnet-ingest"

#: stages re-run after an ingest even if DVC does not track data/ingested as their dependency:
#: ``manifests`` rescans every target spec, so new pairs reach the rounds; when nothing it
#: reads changed its outputs stay identical and DVC skips everything downstream
DEFAULT_REFRESH = ("manifests",)


@functools.cache
def _as_task(step: Callable[..., Any]) -> Task:
    # Side-effecting steps: never cached, never retried blindly (a rerun of the flow recovers).
    return task(step, name=step.__name__.strip("_").replace("_", "-"), cache_policy=NO_CACHE)


def _summary(report: ingest.IngestReport) -> str:
    accepted = Table("accepted", ["pair_id", "inbox name", "size"],
                     [[p.pair_id, p.name, f"{p.height}x{p.width}"] for p in report.accepted + report.recovered])
    rejected = Table("quarantined", ["inbox file", "reason"],
                     [[q.inbox_file, q.reason] for q in report.quarantined])
    parts = [f"**{len(report.accepted)}** pairs accepted, **{len(report.recovered)}** finished from an"
             f" interrupted run, **{len(report.quarantined)}** files quarantined,"
             f" **{len(report.waiting)}** left waiting in the inbox."]
    if accepted.rows:
        parts.append("### Accepted\n\n" + markdown_table(accepted))
    if rejected.rows:
        parts.append("### Quarantined\n\n" + markdown_table(rejected))
    return "\n\n".join(parts)


@flow(name="ucfnet-ingest")
def ingest_flow(
    root: str = ".",
    inbox: str = "data/inbox",
    target: str = "data/ingested",
    quarantine: str = "data/quarantine",
    min_age_seconds: float = 5.0,
    orphan_grace_seconds: float = 3600.0,
    run_pipeline: bool = True,
    pipeline_targets: list[str] | None = None,
    refresh_stages: list[str] | None = None,
    stage_retries: int = 1,
) -> dict[str, Any]:
    """Ingest the inbox under ``root`` (paths relative to it) and, if anything new was accepted
    and ``run_pipeline`` is set, reproduce the pipeline (``pipeline_targets``: only those stages;
    ``refresh_stages``, default :data:`DEFAULT_REFRESH`, are forced so they rescan the data).

    With nothing new, a stale project (``dvc status`` reports changes, e.g. after a run was killed
    midway) is reproduced all the same. Returns counts (``accepted``, ``recovered``, ``quarantined``,
    ``waiting``), the accepted ids, ``resumed`` (the stale stages a run with nothing new resumed)
    and ``busy`` (another ingest held the lock, so this run did nothing).
    """
    logger = get_run_logger()
    paths = ingest.IngestPaths.under(root, inbox=inbox, target=target, quarantine=quarantine)
    try:
        report = ingest.ingest_inbox(paths, min_age_seconds=min_age_seconds,
                                     orphan_grace_seconds=orphan_grace_seconds, run_step=_as_task)
    except ingest.IngestBusyError as busy:
        logger.warning("%s; this run does nothing", busy)
        return {"accepted": 0, "recovered": 0, "quarantined": 0, "waiting": 0, "pair_ids": [], "busy": True,
                "resumed": []}
    for item in report.quarantined:
        logger.warning("quarantined %s: %s", item.inbox_file, item.reason)
    if report.waiting:
        logger.info("left in the inbox for a later run: %s", ", ".join(report.waiting))
    create_markdown_artifact(_summary(report), key=SUMMARY_KEY, description=f"Ingest of {paths.inbox}")
    new = [p.pair_id for p in report.accepted + report.recovered]
    summary = {"accepted": len(report.accepted), "recovered": len(report.recovered),
               "quarantined": len(report.quarantined), "waiting": len(report.waiting), "pair_ids": new,
               "busy": False, "resumed": []}
    if new and run_pipeline:
        logger.info("%d new pairs in %s: starting the pipeline", len(new), paths.target)
        refresh = list(DEFAULT_REFRESH if refresh_stages is None else refresh_stages)
        pipeline_flow(root=root, targets=pipeline_targets, force=refresh, retries=stage_retries)
    elif run_pipeline:
        # An earlier run may have been killed after its pairs were committed: resume a stale project.
        stale = stale_stages(root)
        if stale:
            logger.info("nothing new in %s, but the pipeline is stale (%s): resuming it", paths.inbox,
                        ", ".join(stale))
            pipeline_flow(root=root, targets=pipeline_targets, retries=stage_retries)
            summary["resumed"] = stale
        else:
            logger.info("nothing new in %s and the pipeline is up to date", paths.inbox)
    else:
        logger.info("nothing new in %s", paths.inbox)
    return summary


def main(argv: list[str] | None = None) -> None:
    """Command line: run the ingest flow once."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--root", default=".", help="project root (default: .)")
    parser.add_argument("--inbox", default="data/inbox")
    parser.add_argument("--target", default="data/ingested")
    parser.add_argument("--quarantine", default="data/quarantine")
    parser.add_argument("--no-pipeline", action="store_true", help="do not start the pipeline afterwards")
    args = parser.parse_args(argv)
    with api_session():
        ingest_flow(root=args.root, inbox=args.inbox, target=args.target, quarantine=args.quarantine,
                    run_pipeline=not args.no_pipeline)


if __name__ == "__main__":
    main()
