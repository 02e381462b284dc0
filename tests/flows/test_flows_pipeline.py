"""The pipeline flow on a throwaway DVC project: stage order, DVC caching, retries, artifacts."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from prefect.artifacts import Artifact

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
