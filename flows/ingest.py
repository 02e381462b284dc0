"""The ingest flow: move new unlabelled pairs from the inbox into ``data/ingested``, then adapt.

The steps (recover, scan, validate, commit, quarantine) and their order are :mod:`ucfnet.ingest`
(:func:`~ucfnet.ingest.run.ingest_inbox`); this thin wrapper runs each as a Prefect task,
publishes a summary artifact and, when pairs were accepted, starts a new
adaptation through the pipeline flow. ``pairs:data/ingested?scale=auto`` is one of the default
``targets`` in params.yaml, so the pipeline adapts to the pairs at a scale chosen for them. When
it adds pairs it emits the Prefect event :data:`PAIRS_ADDED_EVENT` (resource
:func:`dataset_resource_id`), on which prefect.yaml's trigger
starts the pipeline deployment. Deployed on a schedule by ``flows/serve.py`` or
``prefect deploy`` (prefect.yaml); run once with::

    python -m flows.ingest --root .
"""

from __future__ import annotations

import argparse
import functools
from collections.abc import Callable
from pathlib import Path
from typing import Any

from prefect import Task, flow, get_run_logger, task
from prefect.artifacts import create_markdown_artifact
from prefect.cache_policies import NO_CACHE
from prefect.events import emit_event

from flows import run_records
from flows.api_server import api_session
from flows.cli_args import ingest_root, positive_int
from flows.cli_errors import check_params, check_writable, run_with_one_line_errors
from flows.dvc_stages import run_dvc, stale_stages
from flows.pipeline import pipeline_flow
from ucfnet.data.rectification import MAX_ROW_OFFSET_PX
from ucfnet.errors import InputFileError
from ucfnet.evaluation.report import Table, markdown_table
from ucfnet.ingest.commit import IngestedPair
from ucfnet.ingest.paths import IngestBusyError, IngestPaths
from ucfnet.ingest.run import IngestReport, ingest_inbox
from ucfnet.ingest.track import dvc_tracked, track_with_dvc
from ucfnet.io.pixel_limit import DEFAULT_MAX_PIXELS, set_max_pixels

SUMMARY_KEY = "ucfnet-ingest"
#: the event an ingest that added pairs emits; prefect.yaml's trigger on the pipeline deployment expects it
PAIRS_ADDED_EVENT = "ucfnet.ingest.pairs-added"
#: the event resource's label that says whether the ingest run itself starts the pipeline (``run_pipeline``):
#: the trigger matches ``"false"`` only, so no ingest starts two pipelines
PIPELINE_STARTED_LABEL = "ucfnet.pipeline-started"

#: stages re-run after an ingest even if DVC does not track data/ingested as their dependency:
#: ``target_manifests`` rescans every target spec, so new pairs reach the rounds; when nothing it
#: reads changed its outputs stay identical and DVC skips everything downstream
DEFAULT_REFRESH = ("target_manifests",)

#: :func:`track_ingested`'s result when nothing was put under DVC
NOT_TRACKED = {"tracked": [], "pushed": False, "ok": True}


@functools.cache
def _as_task(step: Callable[..., Any]) -> Task:
    # Side-effecting steps: never cached, never retried blindly (a rerun of the flow recovers).
    return task(step, name=step.__name__.strip("_").replace("_", "-"), cache_policy=NO_CACHE)


def _row_offset(pair: IngestedPair) -> str:
    if pair.row_offset_px is None:
        return "not judged (too few matches)"
    return f"{pair.row_offset_px:.2f}" + ("" if pair.rectified else " — unrectified: left out of training")


def _unrectified(report: IngestReport) -> list[str]:
    return [p.pair_id for p in report.accepted + report.recovered if not p.rectified]


def _summary(report: IngestReport) -> str:
    accepted = Table("accepted", ["pair_id", "inbox name", "size", "rows off (px)"],
                     [[p.pair_id, p.name, f"{p.height}x{p.width}", _row_offset(p)]
                      for p in report.accepted + report.recovered])
    rejected = Table("quarantined", ["inbox file", "reason"],
                     [[q.inbox_file, q.reason] for q in report.quarantined])
    parts = [f"**{len(report.accepted)}** pairs accepted, **{len(report.recovered)}** finished from an"
             f" interrupted run, **{len(report.quarantined)}** files quarantined,"
             f" **{len(report.waiting)}** left waiting in the inbox."]
    if _unrectified(report):
        parts.append(f"**{len(_unrectified(report))}** accepted pairs are not rectified (rows off by more than"
                     f" {MAX_ROW_OFFSET_PX:g} px): training leaves them out unless the target's spec says"
                     " `?unrectified=keep`.")
    if accepted.rows:
        parts.append("### Accepted\n\n" + markdown_table(accepted))
    if rejected.rows:
        parts.append("### Quarantined\n\n" + markdown_table(rejected))
    return "\n\n".join(parts)


def track_ingested(root: str, target: str, push: bool) -> dict[str, Any]:
    """What the run put under DVC (the ingest itself ``dvc add``-ed each batch before removing its
    inbox copies, :func:`ucfnet.ingest.track.track_with_dvc`), then ``dvc push`` of it if ``push``, so a
    lost disk does not lose the only copy. Outside a DVC project nothing is tracked."""
    logger = get_run_logger()
    present = dvc_tracked(IngestPaths.under(root, target=target), root)
    if not present:
        return dict(NOT_TRACKED)
    logger.info("under DVC: %s (commit the .dvc files; `dvc push` backs the pairs up)",
                ", ".join(p + ".dvc" for p in present))
    if not push:
        return {"tracked": present, "pushed": False, "ok": True}
    code, lines = run_dvc(["push", "--quiet", *(p + ".dvc" for p in present)], root, logger.info)
    if code != 0:
        logger.error("dvc push failed (exit %d): %s", code, " ".join(lines[-3:]))
    return {"tracked": present, "pushed": code == 0, "ok": code == 0}


def dataset_resource_id(target: str) -> str:
    """The event resource id of an ingest target folder: ``data/ingested`` → ``ucfnet.dataset.data/ingested``."""
    return f"ucfnet.dataset.{Path(target).as_posix()}"


def emit_pairs_added(target: str, pair_ids: list[str], pipeline_started: bool) -> None:
    """Emit :data:`PAIRS_ADDED_EVENT` for ``pair_ids`` just added to ``target``; its related resources
    (this flow run, its flow and deployment) are added by Prefect."""
    emit_event(
        event=PAIRS_ADDED_EVENT,
        resource={"prefect.resource.id": dataset_resource_id(target), "prefect.resource.name": target,
                  PIPELINE_STARTED_LABEL: str(pipeline_started).lower()},
        payload={"count": len(pair_ids), "pair_ids": pair_ids},
    )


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
    track: bool = True,
    push: bool = False,
    max_pixels: int | None = None,
) -> dict[str, Any]:
    """Ingest the inbox under ``root`` (paths relative to it) and, if anything new was accepted
    and ``run_pipeline`` is set, reproduce the pipeline (``pipeline_targets``: only those stages;
    ``refresh_stages``, default :data:`DEFAULT_REFRESH`, are forced so they rescan the data).

    With ``track`` the accepted pairs and their manifest are ``dvc add``-ed before their inbox copies
    are removed (a failed ``dvc add`` fails the run with DVC's reason and keeps the inbox copies for
    the next run) and ``dvc push``-ed with ``push``. With nothing new, a stale project (``dvc status`` reports
    changes, e.g. after a run was killed midway) is reproduced all the same. Returns counts
    (``accepted``, ``recovered``, ``quarantined``, ``waiting``), the accepted ids, ``dvc``
    (:func:`track_ingested`'s result), ``resumed`` (the stale stages a run with nothing new
    resumed) and ``busy`` (another ingest held the lock, so this run did nothing).

    A run that added pairs emits :data:`PAIRS_ADDED_EVENT` once they are committed (and tracked),
    before any pipeline starts (:func:`emit_pairs_added`).

    A missing ``root`` raises :class:`~ucfnet.errors.InputFileError` before anything is created.
    A pair over the pixel limit (``max_pixels``; default: ``common.max_pixels`` of the project's
    params.yaml) is quarantined with that reason, judged from its header before it is decoded.
    """
    logger = get_run_logger()
    run_records.claim()
    if not Path(root).is_dir():
        raise InputFileError(f"ingest root {root}: no such directory (the project to ingest into must exist)")
    set_max_pixels(max_pixels or project_max_pixels(Path(root)))
    paths = IngestPaths.under(root, inbox=inbox, target=target, quarantine=quarantine)
    try:
        report = ingest_inbox(paths, min_age_seconds=min_age_seconds, orphan_grace_seconds=orphan_grace_seconds,
                              run_step=_as_task, track=functools.partial(track_with_dvc, root=root) if track else None)
    except IngestBusyError as busy:
        logger.warning("%s; this run does nothing", busy)
        return {"accepted": 0, "recovered": 0, "quarantined": 0, "waiting": 0, "pair_ids": [], "unrectified": [],
                "busy": True, "resumed": [], "dvc": dict(NOT_TRACKED)}
    for item in report.quarantined:
        logger.warning("quarantined %s: %s", item.inbox_file, item.reason)
    if report.waiting:
        logger.info("left in the inbox for a later run: %s", ", ".join(report.waiting))
    create_markdown_artifact(_summary(report), key=SUMMARY_KEY, description=f"Ingest of {paths.inbox}")
    new = [p.pair_id for p in report.accepted + report.recovered]
    for pair in report.accepted + report.recovered:
        if not pair.rectified:
            logger.warning("pair %s (%s): rows off by %.2f px; training leaves it out unless the target's spec"
                           " says ?unrectified=keep", pair.pair_id, pair.name, pair.row_offset_px)
    summary = {"accepted": len(report.accepted), "recovered": len(report.recovered),
               "quarantined": len(report.quarantined), "waiting": len(report.waiting), "pair_ids": new,
               "unrectified": _unrectified(report), "busy": False, "resumed": [],
               "dvc": track_ingested(root, target, push) if track else dict(NOT_TRACKED)}
    if new:
        emit_pairs_added(target, new, pipeline_started=run_pipeline)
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
    elif new:
        logger.info("%d new pairs in %s (the pipeline is not started: run_pipeline is off)", len(new), paths.target)
    else:
        logger.info("nothing new in %s", paths.inbox)
    return summary


def project_max_pixels(root: Path) -> int:
    """``common.max_pixels`` of ``root/params.yaml`` (validated), or the default without a params file."""
    from ucfnet.config import load_params

    path = root / "params.yaml"
    return load_params(path).common.max_pixels if path.is_file() else DEFAULT_MAX_PIXELS


def main(argv: list[str] | None = None) -> None:
    """Command line: run the ingest flow once."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--root", type=ingest_root, default=".",
                        help="project root, a folder with a dvc.yaml or a data/inbox (default: .)")
    parser.add_argument("--inbox", default="data/inbox")
    parser.add_argument("--target", default="data/ingested")
    parser.add_argument("--quarantine", default="data/quarantine")
    parser.add_argument("--no-pipeline", action="store_true", help="do not start the pipeline afterwards")
    parser.add_argument("--no-track", action="store_true", help="do not `dvc add` the ingested pairs")
    parser.add_argument("--push", action="store_true", help="`dvc push` the ingested pairs after adding them")
    parser.add_argument("--max-pixels", type=positive_int, default=None,
                        help="quarantine a pair above this many pixels (default: common.max_pixels of params.yaml)")
    args = parser.parse_args(argv)

    def run() -> None:
        check_params(args.root)
        data = Path(args.root) / "data"
        check_writable(data if data.is_dir() else Path(args.root))
        with api_session():
            ingest_flow(root=args.root, inbox=args.inbox, target=args.target, quarantine=args.quarantine,
                        run_pipeline=not args.no_pipeline, track=not args.no_track, push=args.push,
                        max_pixels=args.max_pixels)

    run_with_one_line_errors("ingest.py", run)


if __name__ == "__main__":
    main()
