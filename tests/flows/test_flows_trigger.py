"""Runs that start on arrival (issue 35, item 4): an ingest that adds pairs emits
``ucfnet.ingest.pairs-added``, and prefect.yaml's trigger on the pipeline deployment starts it.

The end-to-end test is real on every side: a Prefect server (the test harness's, with its trigger
and action services), ``python -m flows.serve`` serving prefect.yaml's pipeline deployment with its
trigger, a real ingest of two pairs, and the real pipeline flow on a throwaway two-stage DVC project.
"""

from __future__ import annotations

import datetime
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import yaml
from counting_project import counting_project
from prefect.cli.deploy._triggers import _initialize_deployment_triggers
from prefect.client.orchestration import get_client
from prefect.client.schemas.filters import DeploymentFilter, DeploymentFilterId, FlowFilter, FlowFilterName
from prefect.events.filters import EventFilter, EventNameFilter, EventOccurredFilter
from prefect.events.schemas.events import Resource
from prefect.exceptions import ObjectNotFound
from prefect.settings import PREFECT_API_URL, temporary_settings
from processes import ctrl_c_as_at_a_terminal

from flows.api_server import flush_to_api
from flows.ingest import DEFAULT_REFRESH, PAIRS_ADDED_EVENT, PIPELINE_STARTED_LABEL, dataset_resource_id, ingest_flow
from flows.serve import build_deployments, parse_args
from ucfnet.data.pairs import pair_id_for

PY = sys.executable
REPO = Path(__file__).resolve().parents[2]
SPEC = yaml.safe_load((REPO / "prefect.yaml").read_text(encoding="utf-8"))
PIPELINE_SPEC = next(d for d in SPEC["deployments"] if d["name"] == "ucfnet-pipeline")


def _png(path: Path, seed: int) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), np.random.default_rng(seed).integers(0, 255, (32, 40, 3), dtype=np.uint8))
    return path


def _resource(target: str, pipeline_started: bool) -> Resource:
    return Resource({"prefect.resource.id": dataset_resource_id(target), "prefect.resource.name": target,
                     PIPELINE_STARTED_LABEL: str(pipeline_started).lower()})


def test_the_trigger_is_prefect_yamls_in_serve_and_deploy() -> None:
    """One definition: prefect.yaml's trigger, read by ``prefect deploy``'s own loader and by flows.serve,
    matches what the ingest emits for data/ingested when the ingest does not start the pipeline itself."""
    served = {d.name: d for d in build_deployments(parse_args([]))}
    (trigger,) = served["ucfnet-pipeline"].triggers
    (deployed,) = _initialize_deployment_triggers("ucfnet-pipeline", [dict(t) for t in PIPELINE_SPEC["triggers"]])
    assert trigger == deployed and trigger.enabled and trigger.posture == "Reactive"
    assert trigger.expect == {PAIRS_ADDED_EVENT} and trigger.parameters == {"force": list(DEFAULT_REFRESH)}
    assert trigger.match.matches(_resource("data/ingested", pipeline_started=False))
    assert not trigger.match.matches(_resource("data/ingested", pipeline_started=True))  # no second pipeline
    assert not trigger.match.matches(_resource("data/elsewhere", pipeline_started=False))
    assert dataset_resource_id("./data/ingested/") == "ucfnet.dataset.data/ingested"
    assert all(not d.triggers for name, d in served.items() if name != "ucfnet-pipeline")
    # the deployed ingest leaves the pipeline to the trigger; --no-pipeline serves no trigger at all
    assert served["ucfnet-ingest"].parameters["run_pipeline"] is False
    assert served["ucfnet-ingest"].schedules  # beside its schedule
    assert all(not d.triggers for d in build_deployments(parse_args(["--no-pipeline"])))


def _wait(what: str, probe: Any, timeout: float, serve: subprocess.Popen[str]) -> Any:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if serve.poll() is not None:
            raise AssertionError(f"flows.serve exited ({serve.returncode}) while waiting for {what}")
        found = probe()
        if found:
            return found
        time.sleep(0.5)
    raise AssertionError(f"timed out after {timeout:.0f} s waiting for {what}")


@dataclass
class TriggeredRun:
    """The pipeline run that the ingest's event started, and how long after the ingest it ended."""

    run: Any
    seconds: float


def _inbox_pairs(project: Path) -> list[str]:
    inbox = project / "data" / "inbox"
    ids = sorted(pair_id_for(_png(inbox / "left" / f"cam{k}.png", k), _png(inbox / "right" / f"cam{k}.png", 50 + k))
                 for k in range(2))
    old = time.time() - 60  # older than the ingest's settling age
    for image in inbox.rglob("*.png"):
        os.utime(image, (old, old))
    return ids


def _ingest_in_process(project: Path, env: dict[str, str]) -> str:
    state = ingest_flow(root=str(project), min_age_seconds=0, run_pipeline=False, track=False, return_state=True)
    flush_to_api()
    return str(state.state_details.flow_run_id)


def _ingest_command_line(project: Path, env: dict[str, str]) -> str:
    """``python -m flows.ingest --no-pipeline``, as a user's cron or shell would run it; its own process
    sends its events to the server in ``env``. Returns its flow run's id."""
    done = subprocess.run([PY, "-m", "flows.ingest", "--root", str(project), "--no-pipeline"], cwd=REPO, env=env,
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stdout + done.stderr
    with get_client(sync_client=True) as client:
        (run,) = client.read_flow_runs(flow_filter=FlowFilter(name=FlowFilterName(any_=["ucfnet-ingest"])))
    return str(run.id)


def _triggered_run(tmp_path: Path, ingest: Callable[[Path, dict[str, str]], str]) -> TriggeredRun:
    """flows.serve serving prefect.yaml's pipeline deployment with its trigger, against the server of
    PREFECT_API_URL; ``ingest`` moves two inbox pairs into data/ingested without starting the pipeline
    and returns its flow run's id. Asserts the event, the automation's action and the run's work."""
    project = tmp_path / "project"
    counting_project(project)
    ids = _inbox_pairs(project)
    # prefect.yaml's pipeline deployment, trigger and all, served alone by the real flows.serve
    spec = tmp_path / "prefect.yaml"
    spec.write_text(yaml.safe_dump({**SPEC, "deployments": [PIPELINE_SPEC]}), encoding="utf-8")
    api_url = PREFECT_API_URL.value()
    env = {**{k: v for k, v in os.environ.items() if not k.startswith("PREFECT_")}, "PREFECT_API_URL": api_url,
           "PREFECT_HOME": str(tmp_path / "prefect-client"), "PREFECT_RUNNER_POLL_FREQUENCY": "1",
           "PYTHONPATH": str(REPO), "OMP_NUM_THREADS": "1", "DVC_NO_ANALYTICS": "1"}
    log = (tmp_path / "serve.log").open("w")
    serve = subprocess.Popen([PY, "-m", "flows.serve", "--spec", str(spec), "--root", str(project)], cwd=REPO,
                             env=env, stdout=log, stderr=subprocess.STDOUT, text=True, start_new_session=True,
                             preexec_fn=ctrl_c_as_at_a_terminal)
    try:
        with get_client(sync_client=True) as client:
            def served_with_trigger() -> Any:
                try:
                    deployment = client.read_deployment_by_name("ucfnet-pipeline/ucfnet-pipeline")
                except ObjectNotFound:  # not registered yet
                    return None
                owned = [a for a in client.read_automations_by_name("ucfnet-pipeline-on-new-pairs")
                         if a.enabled]
                return deployment if owned else None

            deployment = _wait("the served deployment and its automation", served_with_trigger, 120, serve)
            started = time.time()
            # the harness server is the session's: other tests' ingests emitted their own events before.
            # A filter's `until` defaults to the time it is made, so each read makes its own.
            start = datetime.datetime.now(datetime.timezone.utc)

            def events_named(name: str) -> list[Any]:
                occurred = EventOccurredFilter(since=start, until=datetime.datetime.now(datetime.timezone.utc))
                return client.read_events(EventFilter(event=EventNameFilter(name=[name]), occurred=occurred),
                                          limit=10).events

            ingest_run = ingest(project, env)

            (event,) = _wait("the pairs-added event on the server", lambda: events_named(PAIRS_ADDED_EVENT), 30, serve)
            assert event.resource.id == "ucfnet.dataset.data/ingested"
            assert event.resource[PIPELINE_STARTED_LABEL] == "false"
            assert event.payload["count"] == 2 and sorted(event.payload["pair_ids"]) == ids
            assert f"prefect.flow-run.{ingest_run}" in {r.id for r in event.related}

            def completed_run() -> Any:
                runs = client.read_flow_runs(deployment_filter=DeploymentFilter(
                    id=DeploymentFilterId(any_=[deployment.id])))
                return [r for r in runs if r.state and r.state.is_final()]

            (run,) = _wait("the triggered pipeline run to finish", completed_run, 90, serve)
            triggered_after = time.time() - started
            # the automation's own record (persisted a few seconds later): it ran the deployment because of
            # this event, creating this run
            executed = _wait("the automation's action-executed event",
                             lambda: events_named("prefect.automation.action.executed"), 30, serve)
            assert [{"prefect.event." + str(event.id), "prefect.flow-run." + str(run.id)} <= {r.id for r in e.related}
                    for e in executed] == [True], executed
        assert run.state.is_completed(), (run.state, (tmp_path / "serve.log").read_text()[-3000:])
        assert run.parameters == {"root": str(project), "force": ["target_manifests"]}
        assert (project / "ran.log").read_text().split() == ["target_manifests", "adapt"]
        assert (project / "adapted.txt").read_text() == "2"  # the forced rescan saw both new pairs
        return TriggeredRun(run, triggered_after)
    finally:
        if serve.poll() is None:
            os.killpg(serve.pid, signal.SIGINT)
            try:
                serve.wait(timeout=30)
            except subprocess.TimeoutExpired:
                os.killpg(serve.pid, signal.SIGKILL)
        log.close()


def test_ingested_pairs_trigger_a_completed_pipeline_run(prefect_server, tmp_path: Path) -> None:
    triggered = _triggered_run(tmp_path, _ingest_in_process)
    print(f"ingest → event → triggered pipeline run completed in {triggered.seconds:.1f} s")


def test_the_triggered_run_in_the_prefect_ui(tmp_path: Path) -> None:
    """The same trigger on the local server of docs/prefect.md (``prefect server start``, UI and all),
    the ingest run from its command line, and the triggered run's page in headless Chromium: the run
    completed, of the pipeline deployment, created by the automation.
    UCFNET_UI_SCREENSHOTS=DIR keeps the screenshot (docs/prefect.md shows it)."""
    from prefect_ui import look_at_run_page, prefect_server, require_browser

    require_browser()
    with prefect_server(tmp_path / "prefect") as base, temporary_settings(updates={PREFECT_API_URL: f"{base}/api"}):
        triggered = _triggered_run(tmp_path, _ingest_command_line)
        screenshots = Path(os.environ.get("UCFNET_UI_SCREENSHOTS") or tmp_path / "shots")
        texts, shots = look_at_run_page(base, str(triggered.run.id), triggered.run.name,
                                        screenshots / "triggered-run.png")
    assert "Completed" in texts["overview"] and "Deployment\nucfnet-pipeline" in texts["overview"], texts
    assert "ucfnet-pipeline-on-new-pairs" in texts["details"], texts["details"]  # created by the automation
    assert all(shot.stat().st_size > 10_000 for shot in shots)
