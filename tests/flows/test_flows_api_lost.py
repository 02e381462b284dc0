"""A Prefect server that stops mid-run: the pipeline command ends in one line soon after the stage
it was running, and the next session against that server marks the orphaned run CRASHED."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

from prefect_ui import prefect_server

REPO = Path(__file__).resolve().parents[2]
SLOW = ("import pathlib, time; pathlib.Path('started').touch(); time.sleep(20); "
        "pathlib.Path('slow.txt').write_text('done')")


def _project(root: Path) -> None:
    env = {**os.environ, "DVC_NO_ANALYTICS": "1"}
    root.mkdir()
    subprocess.run(["git", "init", "-q"], cwd=root, check=True, env=env)
    subprocess.run([sys.executable, "-m", "dvc", "init", "-q"], cwd=root, check=True, env=env)
    (root / "slow.py").write_text(SLOW)
    (root / "dvc.yaml").write_text(
        f"stages:\n  slow:\n    cmd: {sys.executable} slow.py\n    outs:\n      - slow.txt\n"
        f"  after:\n    cmd: {sys.executable} -c \"open('after.txt', 'w').write('x')\"\n"
        "    deps:\n      - slow.txt\n    outs:\n      - after.txt\n")


def _env(home: Path, base: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("PREFECT_")}
    return {**env, "PREFECT_HOME": str(home), "PREFECT_API_URL": f"{base}/api", "PYTHONPATH": str(REPO),
            "OMP_NUM_THREADS": "1", "DVC_NO_ANALYTICS": "1", "SHELL": "/bin/sh"}


def test_a_server_stopped_mid_run_ends_the_command_in_one_line_and_the_next_run_marks_it_crashed(
        tmp_path: Path) -> None:
    project, home = tmp_path / "project", tmp_path / "prefect"
    _project(project)
    with prefect_server(home) as base:
        env = _env(home, base)
        run = subprocess.Popen([sys.executable, "-m", "flows.pipeline", "--root", str(project)], cwd=REPO,
                               env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        deadline = time.monotonic() + 240
        while not (project / "started").exists():
            assert run.poll() is None and time.monotonic() < deadline, run.communicate()
            time.sleep(0.5)
    # the server is stopped (its process group got SIGTERM) while the stage sleeps
    _out, err = run.communicate(timeout=300)
    ended = time.time()
    assert run.returncode == 2, err
    assert len(err.splitlines()) < 30, err  # the stage's log and one error line, not minutes of retries
    last = err.strip().splitlines()[-1]
    assert last.startswith("pipeline.py: error: the Prefect API at http://127.0.0.1:"), err
    assert "stopped answering; finished: slow; not run: after;" in last and "dvc status" in last, last
    assert "Traceback" not in err
    assert ended - (project / "slow.txt").stat().st_mtime < 45, "the command outlived its last stage by > 45 s"
    assert not (project / "after.txt").exists()
    with prefect_server(home) as base:
        again = subprocess.run([sys.executable, "-m", "flows.pipeline", "--root", str(project)], cwd=REPO,
                               env=_env(home, base), capture_output=True, text=True, timeout=300)
    assert again.returncode == 0, again.stderr
    assert "was left RUNNING by a process that is gone: marked crashed" in again.stderr, again.stderr
    assert (project / "after.txt").read_text() == "x"
