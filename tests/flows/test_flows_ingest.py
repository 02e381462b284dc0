"""The ingest flow under Prefect's test harness: mixed inbox, idempotency, crash and rerun,
and the pipeline it starts on a throwaway DVC project whose stage depends on data/ingested."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml
from counting_project import counting_project
from prefect.artifacts import Artifact
from prefect.client.schemas.schedules import CronSchedule
from prefect.flows import load_flow_from_entrypoint

from flows.ingest import SUMMARY_KEY, ingest_flow
from flows.serve import build_deployments, parse_args
from ucfnet.data.pairs import pair_id_for
from ucfnet.errors import InputFileError
from ucfnet.ingest import commit
from ucfnet.ingest.paths import IngestPaths
from ucfnet.ingest.tables import read_ingested, read_quarantined

OLD = time.time() - 7200
PY = sys.executable
REPO = Path(__file__).resolve().parents[2]


def _png(path: Path, seed: int, hw: tuple[int, int] = (32, 40)) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), np.random.default_rng(seed).integers(0, 255, (*hw, 3), dtype=np.uint8))
    os.utime(path, (OLD, OLD))
    return path


def _inbox(root: Path) -> dict[str, str]:
    """Two good pairs, a corrupt image, a size mismatch, a duplicate, a bad name; name → id."""
    inbox = root / "data" / "inbox"
    ids = {}
    for k in range(2):
        left, right = _png(inbox / "left" / f"cam{k}.png", k), _png(inbox / "right" / f"cam{k}.png", 100 + k)
        ids[f"cam{k}.png"] = pair_id_for(left, right)
    (inbox / "left" / "corrupt.png").write_bytes(b"\x89PNG broken")
    os.utime(inbox / "left" / "corrupt.png", (OLD, OLD))
    _png(inbox / "right" / "corrupt.png", 7)
    _png(inbox / "left" / "wide.png", 8)
    _png(inbox / "right" / "wide.png", 9, hw=(32, 44))
    for side, seed in (("left", 0), ("right", 100)):
        _png(inbox / side / "zz_dup.png", seed)  # the same content as cam0
        _png(inbox / side / "a..b.png", seed + 50)
    return ids


def _files(folder: Path) -> list[str]:
    return sorted(p.relative_to(folder).as_posix() for p in folder.rglob("*") if p.is_file())


def test_mixed_inbox_then_idempotent(prefect_server, tmp_path: Path) -> None:
    ids = _inbox(tmp_path)
    state = ingest_flow(root=str(tmp_path), min_age_seconds=0, run_pipeline=False, return_state=True)
    summary = state.result()
    assert sorted(summary["pair_ids"]) == sorted(ids.values())
    assert summary["quarantined"] == 8 and summary["waiting"] == 0
    target = tmp_path / "data" / "ingested"
    assert _files(target) == sorted(
        ["manifest.parquet", *(f"left/{i}.png" for i in ids.values()), *(f"right/{i}.png" for i in ids.values())]
    )
    paths = IngestPaths.under(tmp_path)
    reasons = {r["inbox_file"]: r["reason"] for r in read_quarantined(paths)}
    assert "corrupt" in reasons["left/corrupt.png"]
    assert "differs" in reasons["right/wide.png"]
    assert "duplicate" in reasons["left/zz_dup.png"]
    assert "'..'" in reasons["left/a..b.png"]
    assert _files(tmp_path / "data" / "inbox") == []
    artifact = Artifact.get(SUMMARY_KEY)
    assert artifact.flow_run_id == state.state_details.flow_run_id and ids["cam1.png"] in artifact.data

    manifest = (target / "manifest.parquet").read_bytes()
    again = ingest_flow(root=str(tmp_path), min_age_seconds=0, run_pipeline=False)
    assert again["accepted"] == 0 and again["quarantined"] == 0
    assert (target / "manifest.parquet").read_bytes() == manifest


def test_crash_after_copy_then_rerun(prefect_server, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    ids = _inbox(tmp_path)

    def crash(*args, **kwargs):
        raise RuntimeError("killed between the copy and the manifest")

    with monkeypatch.context() as patch:
        patch.setattr(commit, "append_manifest", crash)
        state = ingest_flow(root=str(tmp_path), min_age_seconds=0, run_pipeline=False, return_state=True)
    assert state.is_failed()
    target = tmp_path / "data" / "ingested"
    assert len(list((target / "left").iterdir())) == 2 and not (target / "manifest.parquet").exists()

    summary = ingest_flow(root=str(tmp_path), min_age_seconds=0, run_pipeline=False)
    assert sorted(summary["pair_ids"]) == sorted(ids.values()) and summary["recovered"] == 2
    rows = read_ingested(IngestPaths.under(tmp_path))
    assert sorted(r["pair_id"] for r in rows) == sorted(ids.values())  # none lost, none twice
    assert len(list((target / "left").iterdir())) == 2
    assert _files(tmp_path / "data" / "inbox") == []
    reasons = [r["reason"] for r in read_quarantined(IngestPaths.under(tmp_path))]
    assert sum("duplicate" in r for r in reasons) == 2  # only the real duplicate, both sides


def test_new_pairs_start_the_pipeline(prefect_server, tmp_path: Path) -> None:
    # Like the real project: `target_manifests` rescans the data but does not list data/ingested as a
    # dependency, so the ingest forces it; `adapt` re-runs only because its output changed.
    counting_project(tmp_path)
    _inbox(tmp_path)
    ingest_flow(root=str(tmp_path), min_age_seconds=0, stage_retries=0)
    assert (tmp_path / "adapted.txt").read_text() == "2"
    _png(tmp_path / "data" / "inbox" / "left" / "new.png", 300)
    _png(tmp_path / "data" / "inbox" / "right" / "new.png", 301)
    summary = ingest_flow(root=str(tmp_path), min_age_seconds=0, stage_retries=0)
    assert summary["accepted"] == 1 and (tmp_path / "adapted.txt").read_text() == "3"
    summary = ingest_flow(root=str(tmp_path), min_age_seconds=0, stage_retries=0)
    assert summary["accepted"] == 0 and summary["resumed"] == []  # nothing new, up to date: no run
    assert (tmp_path / "ran.log").read_text().split() == ["target_manifests", "adapt"] * 2
    # A run killed after its pairs were committed leaves the project stale (here: adapt's output
    # gone); the next scheduled run, with nothing new, resumes the pipeline.
    (tmp_path / "adapted.txt").unlink()
    summary = ingest_flow(root=str(tmp_path), min_age_seconds=0, stage_retries=0)
    assert summary["accepted"] == 0 and summary["resumed"] == ["adapt"]
    assert (tmp_path / "adapted.txt").read_text() == "3"  # back (DVC restored it from its run cache)


def _git(root: Path, *args: str) -> None:
    subprocess.run(["git", "-c", "user.name=t", "-c", "user.email=t@t", *args], cwd=root, check=True,
                   capture_output=True)


def test_ingested_pairs_survive_a_lost_disk_through_dvc_push_and_pull(prefect_server, tmp_path: Path) -> None:
    project, remote = tmp_path / "project", tmp_path / "remote"
    project.mkdir()
    _git(project, "init", "-q")
    (project / ".gitignore").write_text((REPO / ".gitignore").read_text())  # the repository as shipped
    for args in (["init", "-q"], ["remote", "add", "-d", "local", str(remote)], ["config", "core.autostage", "true"]):
        subprocess.run([PY, "-m", "dvc", *args], cwd=project, check=True, env={**os.environ, "DVC_NO_ANALYTICS": "1"})
    _git(project, "add", "-A")
    _git(project, "commit", "-qm", "project")
    ids = _inbox(project)
    summary = ingest_flow(root=str(project), min_age_seconds=0, run_pipeline=False, push=True)
    assert summary["dvc"] == {"tracked": ["data/ingested/left", "data/ingested/right",
                                          "data/ingested/manifest.parquet"], "pushed": True, "ok": True}
    target = project / "data" / "ingested"
    _git(project, "commit", "-qm", "ingest")  # the .dvc files were staged by DVC's autostage
    before = {name: (target / name).read_bytes() for name in _files(target) if not name.endswith((".dvc", "ignore"))}
    assert len(before) == 5  # two pairs and the manifest

    clone = tmp_path / "clone"
    subprocess.run(["git", "clone", "-q", str(project), str(clone)], check=True)
    assert not (clone / "data" / "ingested" / "manifest.parquet").exists()
    pull = subprocess.run([PY, "-m", "dvc", "pull"], cwd=clone, capture_output=True, text=True,
                          env={**os.environ, "DVC_NO_ANALYTICS": "1"})
    assert pull.returncode == 0, pull.stdout + pull.stderr
    restored = clone / "data" / "ingested"
    assert {name: (restored / name).read_bytes() for name in before} == before
    rows = read_ingested(IngestPaths.under(clone))
    assert sorted(r["pair_id"] for r in rows) == sorted(ids.values())


def test_schedule_in_serve_and_prefect_yaml() -> None:
    spec = yaml.safe_load((REPO / "prefect.yaml").read_text())
    ingest_deployment, *on_demand = build_deployments(parse_args(["--cron", "0 * * * *", "--no-pipeline"]))
    assert ingest_deployment.schedules[0].schedule.cron == "0 * * * *"
    assert ingest_deployment.parameters["run_pipeline"] is False
    assert all(not d.schedules for d in on_demand)
    every_minute = build_deployments(parse_args(["--interval", "60"]))[0]
    assert every_minute.schedules[0].schedule.interval.total_seconds() == 60
    # served and deployed alike: the same names, descriptions, tags, parameters and schedule
    served = build_deployments(parse_args([]))
    assert [d.name for d in served] == [d["name"] for d in spec["deployments"]]
    for deployment, entry in zip(served, spec["deployments"]):
        assert deployment.description == entry["description"] and deployment.tags == entry["tags"]
        assert deployment.parameters == entry["parameters"]
    assert served[0].schedules[0].schedule.cron == spec["deployments"][0]["schedules"][0]["cron"]
    assert served[0].concurrency_limit == 1

    by_name = {d["name"]: d for d in spec["deployments"]}
    ingest_spec = by_name["ucfnet-ingest"]
    assert ingest_spec["entrypoint"] == "flows/ingest.py:ingest_flow"
    CronSchedule(cron=ingest_spec["schedules"][0]["cron"])  # a valid cron string
    for deployment in spec["deployments"]:
        path, name = deployment["entrypoint"].split(":")
        loaded = load_flow_from_entrypoint(str(REPO / path) + ":" + name)
        assert set(deployment["parameters"]) <= set(loaded.parameters.properties)


def _cli_env(tmp_path: Path) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("PREFECT_")}
    return {**env, "PREFECT_HOME": str(tmp_path / "prefect"), "PYTHONPATH": str(REPO), "OMP_NUM_THREADS": "1"}


@pytest.mark.parametrize(("argv", "message"), [
    (["--root", "{missing}", "--no-pipeline"], "argument --root: {missing}: no such directory"),
    (["--max-pixels", "-5", "--no-pipeline"], "argument --max-pixels: -5 is not above 0"),
])
def test_cli_refuses_a_missing_root_or_a_bad_limit_in_one_line(tmp_path: Path, argv: list[str], message: str) -> None:
    missing = tmp_path / "nonexistent"
    run = subprocess.run([PY, "-m", "flows.ingest", *(a.format(missing=missing) for a in argv)], cwd=REPO,
                         env=_cli_env(tmp_path), capture_output=True, text=True, timeout=120)
    assert run.returncode == 2 and run.stdout == ""
    assert run.stderr.splitlines()[-1] == f"ingest.py: error: {message.format(missing=missing)}", run.stderr
    assert not missing.exists()  # no data/.ingested.ingest.lock made in a project that is not there


def test_flow_refuses_a_missing_root_and_creates_nothing(prefect_server, tmp_path: Path) -> None:
    missing = tmp_path / "nonexistent"
    with pytest.raises(InputFileError, match="no such directory"):
        ingest_flow(root=str(missing), run_pipeline=False)
    assert not missing.exists()


def test_cli_without_pipeline_logs_the_accepted_count(tmp_path: Path) -> None:
    _inbox(tmp_path)
    run = subprocess.run([PY, "-m", "flows.ingest", "--root", str(tmp_path), "--no-pipeline", "--no-track"],
                         cwd=REPO, env=_cli_env(tmp_path), capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    assert "2 new pairs in" in run.stderr and "nothing new" not in run.stderr, run.stderr
