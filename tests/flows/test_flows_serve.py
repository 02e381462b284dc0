"""``flows.serve`` from its command line: Ctrl-C pauses the schedules, and a wrong argument is one
argparse error line (exit 2) with nothing started or created."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from processes import ctrl_c_as_at_a_terminal

REPO = Path(__file__).resolve().parents[2]

#: reads, through a fresh guarded server on the same database, whether each deployment is paused
READ_PAUSED = """
import asyncio
from prefect.client.orchestration import get_client
from flows.api_server import api_session

async def read():
    async with get_client() as client:
        for deployment in await client.read_deployments():
            print(deployment.name, deployment.paused)

with api_session():
    asyncio.run(read())
"""


def _env(tmp_path: Path) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("PREFECT_")}
    return {**env, "PREFECT_HOME": str(tmp_path / "prefect"), "PYTHONPATH": str(REPO), "OMP_NUM_THREADS": "1"}


def _wait_for(process: subprocess.Popen[str], text: str, timeout: float) -> list[str]:
    """Lines of ``process`` up to the one holding ``text``; its group is killed after ``timeout``
    seconds, so a process that never says it cannot hang the test."""
    seen: list[str] = []
    timer = threading.Timer(timeout, os.killpg, (process.pid, signal.SIGKILL))
    timer.start()
    try:
        for line in process.stdout or ():
            seen.append(line)
            if text in line:
                break
    finally:
        timer.cancel()
    return seen


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="process groups and signals as on Linux")
def test_ctrl_c_pauses_the_schedules_before_the_server_stops(tmp_path: Path) -> None:
    (tmp_path / "project" / "data" / "inbox").mkdir(parents=True)
    # Its own session, so that the SIGINT below reaches its whole group, as Ctrl-C at a terminal does.
    serve = subprocess.Popen([sys.executable, "-m", "flows.serve", "--root", str(tmp_path / "project"),
                              "--no-pipeline", "--interval", "3600"], cwd=REPO, env=_env(tmp_path),
                             stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True,
                             preexec_fn=ctrl_c_as_at_a_terminal)
    try:
        started = _wait_for(serve, "via the Prefect UI", timeout=240)  # the start message's last line
        assert "via the Prefect UI" in started[-1], "".join(started)
        time.sleep(5)  # the runner starts right after its message
        os.killpg(serve.pid, signal.SIGINT)
        rest, _ = serve.communicate(timeout=120)
        output = "".join(started) + rest
        assert serve.returncode == 0, output
    finally:
        if serve.poll() is None:
            os.killpg(serve.pid, signal.SIGKILL)
    for failure in ("ConnectError", "Traceback", "Error logging to API"):
        assert failure not in output, output
    script = tmp_path / "read_paused.py"
    script.write_text(READ_PAUSED, encoding="utf-8")
    read = subprocess.run([sys.executable, str(script)], cwd=REPO, env=_env(tmp_path), capture_output=True,
                          text=True, timeout=300)
    assert read.returncode == 0, read.stderr
    paused = dict(line.split() for line in read.stdout.splitlines())
    assert paused == {"ucfnet-ingest": "True", "ucfnet-pipeline": "True", "ucfnet-predict-shards": "True"}


@pytest.mark.parametrize(("argv", "message"), [
    (["--interval", "-5"], "argument --interval: -5 is not a finite number above 0"),
    (["--interval", "nan"], "argument --interval: nan is not a finite number"),
    (["--min-age", "-5"], "argument --min-age: -5 is below 0"),
    (["--cron", "bad"], "argument --cron: 'bad' is not a cron expression (e.g. '*/15 * * * *')"),
    (["--spec", "missing.yaml"], "argument --spec: missing.yaml: no such file"),
    (["--root", "/nonexistent"], "argument --root: /nonexistent: no such directory"),
    (["--root", "/proc/self"],
     "argument --root: /proc/self: not a project to ingest into (no dvc.yaml and no data/inbox)"),
])
def test_a_wrong_argument_is_one_error_line(tmp_path: Path, argv: list[str], message: str) -> None:
    run = subprocess.run([sys.executable, "-m", "flows.serve", *argv], cwd=tmp_path, env=_env(tmp_path),
                         capture_output=True, text=True, timeout=120)
    assert run.returncode == 2 and run.stdout == ""
    assert run.stderr.splitlines()[-1] == f"serve.py: error: {message}", run.stderr
    assert "Traceback" not in run.stderr
    assert not Path("/nonexistent").exists()


def test_help_states_the_whole_first_paragraph() -> None:
    run = subprocess.run([sys.executable, "-m", "flows.serve", "--help"], cwd=REPO, capture_output=True,
                         text=True, timeout=120)
    assert run.returncode == 0
    text = " ".join(run.stdout.split())
    assert "the pipeline and the sharded prediction on demand (start them from the UI or" \
           " ``prefect deployment run``)." in text
