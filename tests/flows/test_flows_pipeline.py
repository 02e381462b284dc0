"""The pipeline flow on a throwaway DVC project: stage order, DVC caching, retries, artifacts."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
from prefect.artifacts import Artifact
from processes import alive, parent_of

from flows.artifacts import IMAGES_KEY, METRICS_KEY, STAGES_KEY, metrics_table
from flows.dvc_stages import StageFailedError, stage_order
from flows.pipeline import pipeline_flow

PY = sys.executable

# One script for every stage: log its name (to check order and re-runs), write its output.
STEP_PY = """
import json, os, sys
name, out = sys.argv[1], sys.argv[2]
with open("ran.log", "a") as log:
    log.write(name + "\\n")
if name == "flaky" and not os.path.exists("tried"):
    open("tried", "w").close()
    sys.exit(3)
if name == "broken":
    print("boom")
    sys.exit(2)
os.makedirs(os.path.dirname(out) or ".", exist_ok=True)
with open(out, "w") as handle:
    json.dump({"r1": {"epe": 1.5}, "r2": {"epe": 1.25}} if out.endswith(".json") else name, handle)
"""

# evaluate is declared first: the order must come from the graph, not from the file
DVC_YAML = f"""
stages:
  evaluate:
    cmd: {PY} step.py evaluate metrics/iterate.json
    deps:
      - r1.txt
      - r2.txt
    metrics:
      - metrics/iterate.json:
          cache: false
  prepare:
    cmd: {PY} step.py prepare a.txt
    outs:
      - a.txt
  predict:
    foreach: [r1, r2]
    do:
      cmd: {PY} step.py predict@${{item}} ${{item}}.txt
      deps:
        - a.txt
      outs:
        - ${{item}}.txt
"""

EXPECTED = ["prepare", "predict@r1", "predict@r2", "evaluate"]


def _dvc_project(root: Path, dvc_yaml: str) -> Path:
    root.mkdir(parents=True, exist_ok=True)
    env = {**os.environ, "DVC_NO_ANALYTICS": "1"}
    subprocess.run(["git", "init", "-q"], cwd=root, check=True, env=env)
    subprocess.run([PY, "-m", "dvc", "init", "-q"], cwd=root, check=True, env=env)
    (root / "dvc.yaml").write_text(dvc_yaml)
    (root / "step.py").write_text(STEP_PY)
    return root


def _ran(root: Path) -> list[str]:
    log = root / "ran.log"
    return log.read_text().split() if log.exists() else []


def test_stage_order_follows_the_dvc_graph(tmp_path: Path) -> None:
    root = _dvc_project(tmp_path / "proj", DVC_YAML)
    assert stage_order(root) == EXPECTED
    assert stage_order(root, ["predict@r2"]) == ["prepare", "predict@r2"]
    with pytest.raises(StageFailedError, match="unknown stage"):
        stage_order(root, ["nope"])


def test_pipeline_runs_in_order_then_skips_everything(prefect_server, tmp_path: Path) -> None:
    root = _dvc_project(tmp_path / "proj", DVC_YAML)
    (root / "docs" / "report" / "figures").mkdir(parents=True)
    (root / "docs" / "report" / "figures" / "fig.png").write_bytes(b"\x89PNG\r\n\x1a\nfake")
    state = pipeline_flow(root=str(root), retries=0, return_state=True)
    first = state.result()
    assert [r["stage"] for r in first] == EXPECTED
    assert _ran(root) == EXPECTED  # each command ran once, dependencies first
    assert all(r["status"] == "ran" for r in first)

    stages = Artifact.get(STAGES_KEY)
    assert stages is not None and stages.flow_run_id == state.state_details.flow_run_id
    assert "predict@r2" in str(stages.data)
    metrics = Artifact.get(METRICS_KEY)
    assert metrics is not None and "1.2500" in metrics.data and "metrics/iterate.json" in metrics.data
    images = Artifact.get(IMAGES_KEY)
    assert images is not None and "data:image/png;base64," in images.data

    second = pipeline_flow(root=str(root), retries=0)
    assert _ran(root) == EXPECTED  # nothing re-ran
    assert [r["status"] for r in second] == ["cached"] * 4


def test_retry_then_failure_marks_downstream_not_run(prefect_server, tmp_path: Path) -> None:
    flaky = f"""
stages:
  flaky:
    cmd: {PY} step.py flaky flaky.txt
    outs:
      - flaky.txt
  broken:
    cmd: {PY} step.py broken never.txt
    deps:
      - flaky.txt
    outs:
      - never.txt
  after:
    cmd: {PY} step.py after after.txt
    deps:
      - never.txt
    outs:
      - after.txt
"""
    root = _dvc_project(tmp_path / "flaky", flaky)
    state = pipeline_flow(root=str(root), retries=1, retry_delay_seconds=0, return_state=True)
    assert state.is_failed()
    with pytest.raises(StageFailedError, match="broken"):
        state.result()
    stages = Artifact.get(STAGES_KEY)
    assert stages.flow_run_id == state.state_details.flow_run_id
    rows = {row["stage"]: row["status"] for row in json.loads(stages.data)}
    assert rows == {"flaky": "ran", "broken": "failed", "after": "not run"}  # flaky passed on retry
    assert _ran(root) == ["flaky", "flaky", "broken", "broken"]  # one retry each, nothing downstream
    assert not (root / "after.txt").exists()


def test_metrics_table_shapes() -> None:
    by_round = metrics_table({"r1": {"d1": 5.2, "x": {"y": 1}}, "r2": {"d1": 3.6}}, "t")
    assert by_round.columns == ["key", "d1", "x.y"] and by_round.rows[1] == ["r2", 3.6, None]
    records = metrics_table([{"round": "r1", "epe": 1.0}], "t")
    assert records.rows == [["r1", 1.0]]
    flat = metrics_table({"epe": 2.0, "n_pairs": 3}, "t")
    assert flat.columns == ["epe", "n_pairs"] and flat.rows == [[2.0, 3]]


# A stage-like entry point: the real start and run of every stage, then a long, half-written output.
SLOW_STAGE_PY = """
import os, sys, time
from pathlib import Path
from ucfnet.io.atomic import atomic_directory
from ucfnet.runtime.stage import run_stage, start_stage

def main():
    start_stage("pretrain", params_path=sys.argv[1])
    with atomic_directory(Path("runs/pretrain")) as tmp:
        (tmp / "model.pt").write_bytes(b"half-written")
        Path("pids").write_text(f"{os.getpid()} {os.getppid()}")
        time.sleep(300)

run_stage(main)
"""


#: every flow run's flow name and state, read through a fresh guarded server on the same database
READ_RUNS = """
from prefect.client.orchestration import get_client
from flows.api_server import api_session

with api_session(), get_client(sync_client=True) as client:
    flows = {flow.id: flow.name for flow in client.read_flows()}
    for run in client.read_flow_runs():
        print(flows[run.flow_id], run.state.type.value)
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG and /proc are Linux's")
def test_sigkill_of_the_flow_stops_dvc_and_its_stage_and_the_next_session_marks_it_crashed(tmp_path: Path) -> None:
    repo = Path(__file__).resolve().parents[2]
    project = _dvc_project(tmp_path / "project", f"""
stages:
  pretrain:
    cmd: {PY} slow_stage.py {repo / "params.yaml"}
    outs:
      - runs/pretrain
""")
    (project / "slow_stage.py").write_text(SLOW_STAGE_PY)
    env = {k: v for k, v in os.environ.items() if not k.startswith("PREFECT_")}
    # DVC runs a stage's cmd with $SHELL -c; dash (/bin/sh) keeps itself between dvc and the stage
    env.update(PREFECT_HOME=str(tmp_path / "prefect"), PYTHONPATH=str(repo), OMP_NUM_THREADS="1", SHELL="/bin/sh")
    flow = subprocess.Popen([PY, "-m", "flows.pipeline", "--root", str(project), "--retries", "0"], cwd=repo,
                            env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    pids = project / "pids"
    try:
        deadline = time.monotonic() + 240
        while not pids.exists() and flow.poll() is None and time.monotonic() < deadline:
            time.sleep(0.2)
        time.sleep(0.2)  # the file is written in one call; let it land
        stage, shell = map(int, pids.read_text().split())
        # dash stays between dvc and the stage; a shell that exec-s its command leaves none
        dvc = parent_of(shell) if Path(f"/proc/{shell}/comm").read_text().strip() == "sh" else shell
        flow.kill()  # SIGKILL: no handler of the flow runs
        flow.wait()
        deadline = time.monotonic() + 30
        while any(map(alive, (stage, shell, dvc))) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not alive(dvc), "dvc repro outlived its killed flow"
        assert not alive(stage), "the stage outlived its killed dvc repro"
        assert not alive(shell), "the shell DVC ran the stage in outlived its killed dvc repro"
        assert [p.name for p in (project / "runs").iterdir()] == [".locks"]  # unwound: no temporary output
        # the next flow session marks the killed run crashed instead of leaving it RUNNING for ever
        again = subprocess.run([PY, "-m", "flows.ingest", "--root", str(project), "--no-pipeline", "--no-track"],
                               cwd=repo, env=env, capture_output=True, text=True, timeout=300)
        assert again.returncode == 0, again.stderr
        assert "was left RUNNING by a process that is gone: marked crashed" in again.stderr, again.stderr
        (tmp_path / "read_runs.py").write_text(READ_RUNS)
        read = subprocess.run([PY, str(tmp_path / "read_runs.py")], cwd=repo, env=env, capture_output=True,
                              text=True, timeout=300)
        assert read.returncode == 0, read.stderr
        assert sorted(read.stdout.splitlines()) == ["ucfnet-ingest COMPLETED", "ucfnet-pipeline CRASHED"]
    finally:
        flow.kill()
        for pid in map(int, pids.read_text().split()) if pids.exists() else ():
            for each in (pid, parent_of(pid)):
                if each > 1 and alive(each):
                    os.kill(each, 9)
