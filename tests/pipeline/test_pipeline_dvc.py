"""End to end: `dvc repro` of the whole pipeline on the tiny profile, in a throwaway copy of the repo.

One module-scoped copy runs the full pipeline once; the tests then check caching, a targeted
re-run after a threshold change, experiments and params diffs against it. Marked slow (about a
few minutes on 2 cores); it is the test that proves the README's main command works.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from ucfnet.config import load_params
from ucfnet.data.formats import read_kitti_disparity, read_pfm
from ucfnet.data.rescale import scaled_size
from ucfnet.inference.store import read_prediction, read_prediction_table
from ucfnet.io.checkpoints import load_checkpoint
from ucfnet.pseudo_labels.store import read_label_table

ROOT = Path(__file__).resolve().parents[2]
TINY = ROOT / "tests" / "fixtures" / "params_tiny.yaml"

pytestmark = pytest.mark.slow

ALL_STAGES = {
    "validate", "prepare", "source_manifests", "target_manifests",
    "pretrain", "area_net", "predict@r1", "filter@r1", "adapt@r1",
    "predict@r2", "filter@r2", "adapt@r2", "iterate", "mono_train", "evaluate",
    "label_sources@r1", "label_sources@r2",
}
# what a change of round 2's filter re-runs (validate checks every edit; its output is unchanged)
ROUND_TWO_ON = {"validate", "filter@r2", "label_sources@r2", "adapt@r2", "iterate", "mono_train", "evaluate"}


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["PATH"] = f"{Path(sys.executable).parent}{os.pathsep}{env.get('PATH', '')}"
    env["DVC_NO_ANALYTICS"] = "1"
    env["OMP_NUM_THREADS"] = "2"
    env.setdefault("GIT_AUTHOR_NAME", "ucfnet tests")
    env.setdefault("GIT_AUTHOR_EMAIL", "tests@ucfnet.invalid")
    env.setdefault("GIT_COMMITTER_NAME", "ucfnet tests")
    env.setdefault("GIT_COMMITTER_EMAIL", "tests@ucfnet.invalid")
    return env


def run(cmd: list[str], cwd: Path, check: bool = True) -> subprocess.CompletedProcess[str]:
    result = subprocess.run(cmd, cwd=cwd, env=_env(), capture_output=True, text=True, timeout=1800)
    if check and result.returncode != 0:
        raise AssertionError(f"{' '.join(cmd)} failed ({result.returncode}):\n{result.stdout}\n{result.stderr}")
    return result


def ran_stages(output: str) -> set[str]:
    """Stages `dvc repro` actually executed (it prints "Running stage 'NAME':")."""
    return {line.split("'")[1] for line in output.splitlines() if line.startswith("Running stage '")}


def _project_files() -> list[str]:
    listed = subprocess.run(
        ["git", "ls-files", "--cached", "--others", "--exclude-standard"],
        cwd=ROOT, capture_output=True, text=True, check=True,
    ).stdout.split("\n")
    skip = ("docs/report/", "metrics/", "plots/", "dvc.lock")
    return [name for name in listed if name and not name.startswith(skip) and (ROOT / name).is_file()]


def make_project(copy: Path, params_text: str, message: str) -> Path:
    """A git + DVC copy of the repository in ``copy`` with ``params_text`` as params.yaml, committed."""
    for name in _project_files():
        target = copy / name
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(ROOT / name, target)
    (copy / "params.yaml").write_text(params_text)
    run(["git", "init", "-q"], copy)
    run(["git", "add", "-A"], copy)
    run(["git", "commit", "-qm", message], copy)
    return copy


@pytest.fixture(scope="module")
def project(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A git + DVC copy of the repository with the tiny profile as params.yaml."""
    return make_project(tmp_path_factory.mktemp("ucfnet-repo"), TINY.read_text(), "tiny profile")


@pytest.fixture(scope="module")
def first_repro(project: Path) -> subprocess.CompletedProcess[str]:
    result = run(["dvc", "repro"], project)
    run(["git", "add", "-A"], project)
    run(["git", "commit", "-qm", "first repro"], project)
    return result


def test_fresh_repro_runs_every_stage(project: Path, first_repro: subprocess.CompletedProcess[str]) -> None:
    assert ran_stages(first_repro.stdout) == ALL_STAGES
    for path in ["runs/iterate/model.pt", "runs/iterate/ledger.parquet", "docs/report/report.md",
                 "metrics/evaluate.json", "metrics/mono.json", "metrics/rounds/r2/labels.json"]:
        assert (project / path).is_file(), path
    shown = json.loads(run(["dvc", "metrics", "show", "--json"], project).stdout)
    assert shown, "dvc metrics show listed nothing"


def test_second_repro_runs_nothing(project: Path, first_repro: subprocess.CompletedProcess[str]) -> None:
    again = run(["dvc", "repro"], project)
    assert ran_stages(again.stdout) == set()


def test_a_typo_anywhere_fails_first_and_deletes_nothing(
    project: Path, first_repro: subprocess.CompletedProcess[str],
) -> None:
    params = yaml.safe_load((project / "params.yaml").read_text())
    params["rounds"]["r1"]["treshold"] = params["rounds"]["r1"].pop("threshold")  # read by filter@r1
    params["foo"] = 1                                                              # read by no stage
    (project / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    kept = ["metrics/rounds/r1/labels.json", "metrics/pretrain.json", "runs/pretrain/live/plots/metrics/loss.tsv",
            "runs/rounds/r1/live/plots/metrics/loss.tsv", "runs/rounds/r1/labels/labels.parquet"]
    before = {name: (project / name).read_bytes() for name in kept}
    result = run(["dvc", "repro"], project, check=False)
    run(["git", "checkout", "--", "params.yaml"], project)
    output = result.stdout + result.stderr
    assert result.returncode != 0 and ran_stages(result.stdout) == {"validate"}
    assert "unknown key 'rounds.r1.treshold'" in output and "unknown key 'foo'" in output
    assert {name: (project / name).read_bytes() for name in kept} == before  # nothing deleted or rewritten
    # fixed: at most the check runs again (its output is the same), and nothing downstream is stale
    assert ran_stages(run(["dvc", "repro"], project).stdout) <= {"validate"}


def test_prefect_pipeline_flow_reruns_nothing_and_reports(
    project: Path, first_repro: subprocess.CompletedProcess[str], prefect_server: None,
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """The Prefect pipeline flow on the real stage graph honours DVC's cache and attaches artifacts."""
    from prefect.artifacts import Artifact

    from flows.artifacts import IMAGES_KEY, METRICS_KEY, STAGES_KEY
    from flows.pipeline import pipeline_flow

    monkeypatch.setenv("PATH", _env()["PATH"])
    rows = pipeline_flow(root=str(project), retries=0)
    assert {row["stage"] for row in rows} == ALL_STAGES
    assert all(row["status"] == "cached" for row in rows), rows
    metrics = Artifact.get(METRICS_KEY)
    assert metrics is not None and "metrics/evaluate.json" in metrics.data
    assert Artifact.get(STAGES_KEY) is not None
    images = Artifact.get(IMAGES_KEY)
    assert images is not None and "data:image/png;base64," in images.data


def test_the_pipeline_flow_run_in_the_prefect_ui(
    project: Path, first_repro: subprocess.CompletedProcess[str], tmp_path: Path,
) -> None:
    """The local server of docs/prefect.md, the pipeline flow's command line on the tiny project
    (its own process, so its task runs reach that server and no other), and the run's page in
    headless Chromium: the run, its task runs, its artifacts and the report images are shown.
    UCFNET_UI_SCREENSHOTS=DIR keeps the screenshots (docs/prefect.md shows one)."""
    import httpx
    from prefect_ui import look_at_flow_run, prefect_server, require_browser

    from flows.artifacts import IMAGES_KEY, METRICS_KEY, STAGES_KEY

    require_browser()
    with prefect_server(tmp_path / "prefect") as base:
        env = {**_env(), "PREFECT_API_URL": f"{base}/api", "PREFECT_HOME": str(tmp_path / "prefect")}
        flow = subprocess.run([sys.executable, "-m", "flows.pipeline", "--root", str(project), "--retries", "0"],
                              cwd=ROOT, env=env, capture_output=True, text=True, timeout=900)
        assert flow.returncode == 0, flow.stdout + flow.stderr
        runs = httpx.post(f"{base}/api/flow_runs/filter", json={"sort": "START_TIME_DESC", "limit": 1}).json()
        assert runs and runs[0]["state_type"] == "COMPLETED", runs
        shots = Path(os.environ.get("UCFNET_UI_SCREENSHOTS") or tmp_path / "shots")
        look = look_at_flow_run(base, runs[0]["id"], runs[0]["name"], "dvc-repro-evaluate",
                                [STAGES_KEY, METRICS_KEY, IMAGES_KEY], IMAGES_KEY, shots)
    assert "Completed" in look.texts["overview"] and "ucfnet-pipeline" in look.texts["overview"]
    assert {f"dvc-repro-{stage}" for stage in ("evaluate", "iterate", "mono_train")} <= set(
        look.texts["task runs"].split()
    )
    figures = sorted((project / "docs" / "report" / "figures").glob("*.png"))
    assert figures and look.rendered_images == len(figures), (look.rendered_images, figures)
    assert all(shot.stat().st_size > 10_000 for shot in look.screenshots)


def test_the_teacher_recipe_of_docs_teacher_md_on_round_two(
    project: Path, first_repro: subprocess.CompletedProcess[str], tmp_path: Path,
) -> None:
    """docs/teacher.md's ONNX recipe, command by command, on the tiny project's round 2: ``ucfnet export``
    of the model that predicts round 2 (one fixed-size graph a target size), ``ucfnet teach`` into
    ``data/teachers/NAME``, ``dvc add``, ``dvc exp run -S …``. Only round 2 on re-runs; the teacher's
    maps are that network's own predictions (the ONNX route changes nothing); its labels are the round's;
    a missing map stops ``filter@r2`` in one line naming the pair."""
    pytest.importorskip("onnxruntime")
    params = load_params(project / "params.yaml")
    table = read_prediction_table(project / "runs/rounds/r2/predictions")
    sizes = sorted({scaled_size(h, w, scale) for h, w, scale in zip(table["height"], table["width"], table["scale"])})
    graphs = []
    for height, width in sizes:
        graphs.append(tmp_path / f"teacher-{height}x{width}.onnx")
        run(["ucfnet", "export", "--checkpoint", params.rounds["r2"].predict_model, "--format", "onnx",
             "--height", str(height), "--width", str(width), str(graphs[-1])], project)
    specs = [spec for spec in params.targets if not spec.startswith("pairs:")]
    run(["ucfnet", "teach", *[arg for graph in graphs for arg in ("--onnx", str(graph))],
         *[arg for spec in specs for arg in ("--dataset", spec)], "--out", "data/teachers/release", "--right-view"],
        project)
    run(["dvc", "add", "data/teachers/release"], project)
    overrides = ["rounds.r2.filter=teacher", "rounds.r2.teacher.maps=data/teachers/release",
                 "rounds.r2.teacher.agreement_px=1.0", "mono.filter=area", "mono.threshold=0.2"]
    result = run(["dvc", "exp", "run", *[arg for kv in overrides for arg in ("-S", kv)], "--name", "teacher-onnx"],
                 project)
    assert ran_stages(result.stdout) == ROUND_TWO_ON

    teacher = project / "data" / "teachers" / "release"
    for pair_id, npz in zip(table["pair_id"], table["npz"]):
        network = read_prediction(project / "runs/rounds/r2/predictions" / npz).disparity
        taught = read_pfm(teacher / f"{pair_id}.pfm")
        assert taught.shape == network.shape, pair_id
        assert np.median(np.abs(taught - network)) < 0.01, pair_id
    labels = read_label_table(project / "runs/rounds/r2/labels")
    assert set(labels["filter"]) == {"teacher"} and (labels["density"] > 0.5).all()
    first = labels.iloc[0]
    stored = read_kitti_disparity(project / "runs/rounds/r2/labels" / first["label_path"])
    kept = stored > 0
    np.testing.assert_allclose(stored[kept], read_pfm(teacher / f"{first['pair_id']}.pfm")[kept], atol=1 / 256)

    (teacher / f"{first['pair_id']}.pfm").unlink()
    failed = run(["dvc", "repro", "filter@r2"], project, check=False)
    assert failed.returncode != 0 and f"no teacher map for pair {first['pair_id']}" in failed.stdout + failed.stderr
    run(["dvc", "remove", "data/teachers/release.dvc"], project)
    shutil.rmtree(teacher)
    run(["git", "checkout", "HEAD", "--", "."], project)
    run(["dvc", "checkout", "-q"], project, check=False)


def test_pixel_uncertainty_change_reruns_area_net_onward(
    project: Path, first_repro: subprocess.CompletedProcess[str]
) -> None:
    """The σ read-out is applied by area_net, so the 20-step pre-training is kept; the new area-net
    checkpoint carries the read-out to every round."""
    params = yaml.safe_load((project / "params.yaml").read_text())
    assert params["model"]["pixel_uncertainty"] == "cascade"
    assert load_checkpoint(project / "runs/area_net/model.pt").stereo.config["pixel_uncertainty"] == "cascade"
    params["model"]["pixel_uncertainty"] = "final_stage"
    (project / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    result = run(["dvc", "repro"], project)
    assert ran_stages(result.stdout) == ALL_STAGES - {"prepare", "source_manifests", "target_manifests", "pretrain"}
    for model in ("runs/area_net/model.pt", "runs/iterate/model.pt"):
        assert load_checkpoint(project / model).stereo.config["pixel_uncertainty"] == "final_stage", model
    # every git-tracked output too, from HEAD (autostage put the new dvc.lock and metrics in the index)
    run(["git", "checkout", "HEAD", "--", "."], project)
    run(["dvc", "checkout", "-q"], project, check=False)


def test_a_threshold_change_is_diffed_reruns_round_two_onward_and_is_listed(
    project: Path, first_repro: subprocess.CompletedProcess[str]
) -> None:
    params = yaml.safe_load((project / "params.yaml").read_text())
    params["rounds"]["r2"]["threshold"] = 0.35
    (project / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    diff = run(["dvc", "params", "diff"], project).stdout
    assert "rounds.r2.threshold" in diff and "0.35" in diff
    result = run(["dvc", "exp", "run", "--name", "r2-t035"], project)
    # validate checks every edit; its output is unchanged, so only the stages reading the key re-run
    assert ran_stages(result.stdout) == ROUND_TWO_ON
    shown = run(["dvc", "exp", "show", "--no-pager", "--json"], project).stdout
    assert "r2-t035" in shown
    table = run(["dvc", "exp", "show", "--no-pager", "--md"], project).stdout
    assert "rounds.r2.threshold" in table or "threshold" in table


def test_a_checkout_restores_every_output(project: Path, first_repro: subprocess.CompletedProcess[str]) -> None:
    shutil.rmtree(project / "runs")
    run(["dvc", "checkout", "-q"], project)
    assert "up to date" in run(["dvc", "status"], project).stdout.lower()
    assert ran_stages(run(["dvc", "repro"], project).stdout) <= {"validate"}


def test_bad_params_fail_before_work(project: Path, first_repro: subprocess.CompletedProcess[str]) -> None:
    params = yaml.safe_load((project / "params.yaml").read_text())
    params["model"]["max_disp"] = 100
    (project / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    before = (project / "runs" / "pretrain" / "model.pt").stat().st_mtime_ns
    result = run(["dvc", "repro", "pretrain"], project, check=False)
    run(["git", "checkout", "--", "params.yaml"], project)
    assert result.returncode != 0
    assert "model.max_disp" in result.stdout + result.stderr
    assert "multiple of 32" in result.stdout + result.stderr
    # persist: true outs and atomic writes: the failed stage left the earlier model in place
    assert (project / "runs" / "pretrain" / "model.pt").stat().st_mtime_ns == before


