"""The pipeline flow: every DVC stage as a Prefect task, in DVC's dependency order.

Each task runs ``dvc repro --single-item STAGE``, so DVC alone decides whether a stage is stale;
a second run of an unchanged project re-runs nothing (each task logs DVC's "didn't change,
skipping"). Run once from the repository root::

    python -m flows.pipeline --root .
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

from prefect import flow, get_run_logger, task
from prefect.cache_policies import NO_CACHE

from flows import run_records
from flows.api_server import api_session
from flows.api_watch import end_if_lost
from flows.artifacts import publish_pipeline_artifacts
from flows.cli_args import dvc_project
from flows.cli_errors import check_params, check_writable, run_with_one_line_errors
from flows.dvc_stages import SKIPPED_MARK, StageFailedError, run_dvc, stage_order

DEFAULT_METRICS = ("metrics/iterate.json", "metrics/evaluate.json", "metrics/mono.json")
DEFAULT_IMAGES = ("docs/report/figures/*.png",)

#: lines of a failed stage's output quoted in the error
TAIL_LINES = 15


@task(cache_policy=NO_CACHE)
def run_stage(root: str, stage: str, force: bool = False) -> dict[str, Any]:
    """``dvc repro --single-item [--force] STAGE``, its output streamed to the task's log."""
    logger = get_run_logger()
    started = time.monotonic()
    code, lines = run_dvc(["repro", "--single-item", *(["--force"] if force else []), stage], root, logger.info)
    seconds = round(time.monotonic() - started, 2)
    if code != 0:
        tail = "\n".join(lines[-TAIL_LINES:])
        raise StageFailedError(f"DVC stage {stage!r} failed (exit code {code}) in {root}:\n{tail}")
    status = "cached" if any(SKIPPED_MARK in line for line in lines) else "forced" if force else "ran"
    return {"stage": stage, "status": status, "seconds": seconds}


@task(cache_policy=NO_CACHE)
def publish_artifacts(root: str, stage_runs: list[dict[str, Any]], metrics_files: list[str],
                      report_images: list[str]) -> list[str]:
    """Stage table, metrics tables and report images as artifacts of this run."""
    return publish_pipeline_artifacts(Path(root), stage_runs, metrics_files, report_images)


def _finished(runs: list[dict[str, Any]]) -> list[str]:
    return [run["stage"] for run in runs if run["status"] in ("ran", "cached", "forced")]


@flow(name="ucfnet-pipeline")
def pipeline_flow(
    root: str = ".",
    targets: list[str] | None = None,
    force: list[str] | None = None,
    retries: int = 1,
    retry_delay_seconds: float = 10.0,
    metrics_files: list[str] | None = None,
    report_images: list[str] | None = None,
) -> list[dict[str, Any]]:
    """Reproduce the DVC pipeline in ``root`` stage by stage (``targets``: only those stages and
    their upstream). Stages run one at a time because DVC locks the repository per ``repro``.
    Stages in ``force`` run even when DVC finds them current (``--force``); their downstream
    still re-runs only if the forced stage's outputs changed.

    ``metrics_files`` (default :data:`DEFAULT_METRICS`) are JSON files shown as tables, and
    ``report_images`` (default :data:`DEFAULT_IMAGES`) glob patterns of PNGs shown as images;
    missing ones are skipped. Paths are relative to ``root``.

    Returns one row a stage: ``stage``, ``status`` (ran / cached / forced / failed / not run),
    ``seconds``.
    Raises :class:`StageFailedError` after the artifacts are written when a stage fails for good.
    """
    logger = get_run_logger()
    run_records.claim()
    order = stage_order(root, targets)
    forced = set(force or ())
    if forced - set(order):
        unknown = forced - set(stage_order(root))  # outside ``targets`` is fine; not a stage is not
        if unknown:
            raise StageFailedError(f"cannot force {', '.join(sorted(unknown))}: no such stage in {root}")
    logger.info("DVC stage order: %s", " → ".join(order))
    runs: list[dict[str, Any]] = []
    failure: BaseException | None = None
    for index, stage in enumerate(order):
        end_if_lost("pipeline.py", _finished(runs), order[index:], root)
        if failure is not None:
            runs.append({"stage": stage, "status": "not run", "seconds": 0.0})
            continue
        state = run_stage.with_options(
            task_run_name=f"dvc-repro-{stage}", retries=retries, retry_delay_seconds=retry_delay_seconds,
        )(root, stage, stage in forced, return_state=True)
        if state.is_completed():
            runs.append(state.result())
        else:
            failure = state.result(raise_on_failure=False)
            runs.append({"stage": stage, "status": "failed", "seconds": 0.0})
    end_if_lost("pipeline.py", _finished(runs), [], root)
    publish_artifacts(root, runs, list(DEFAULT_METRICS if metrics_files is None else metrics_files),
                      list(DEFAULT_IMAGES if report_images is None else report_images))
    if failure is not None:
        raise failure if isinstance(failure, BaseException) else StageFailedError(str(failure))
    return runs


def main(argv: list[str] | None = None) -> None:
    """Command line: run the pipeline flow once."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--root", type=dvc_project, default=".",
                        help="the DVC project, a folder with a dvc.yaml (default: .)")
    parser.add_argument("--target", action="append", dest="targets", help="stage to reproduce (repeatable)")
    parser.add_argument("--force", action="append", help="stage to run even if DVC finds it current (repeatable)")
    parser.add_argument("--retries", type=int, default=1, help="retries of a failed stage (default: 1)")
    args = parser.parse_args(argv)

    def run() -> None:
        check_params(args.root)
        check_writable(Path(args.root))
        with api_session():
            pipeline_flow(root=args.root, targets=args.targets, force=args.force, retries=args.retries)

    run_with_one_line_errors("pipeline.py", run)


if __name__ == "__main__":
    main()
