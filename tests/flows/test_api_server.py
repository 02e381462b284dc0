"""The flows' temporary Prefect server dies with its flow process, even after SIGKILL."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from prefect.settings import PREFECT_API_URL, temporary_settings
from processes import alive

from flows.api_server import api_session

REPO = Path(__file__).resolve().parents[2]

SLEEPING_FLOW = """
import time
from prefect import flow
from flows.api_server import guarded_server

@flow
def sleeper():
    print("FLOW RUNNING", flush=True)
    time.sleep(300)

with guarded_server() as (url, pid):
    print("SERVER", pid, flush=True)
    from prefect.settings import PREFECT_API_URL, temporary_settings
    with temporary_settings(updates={PREFECT_API_URL: url}):
        sleeper()
"""


def _servers_of(parent: int) -> list[int]:
    """Pids of live ``flows.api_server`` processes started for ``parent`` (Linux /proc)."""
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            argv = (entry / "cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        if b"flows.api_server" in argv and str(parent).encode() in argv:
            found.append(int(entry.name))
    return found


def _env(tmp_path: Path) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("PREFECT_")}
    return {**env, "PREFECT_HOME": str(tmp_path / "prefect"), "PYTHONPATH": str(REPO)}


@pytest.mark.skipif(not Path("/proc/self/cmdline").exists(), reason="needs Linux /proc")
def test_sigkill_of_the_flow_process_stops_its_server(tmp_path: Path) -> None:
    script = tmp_path / "sleeper.py"
    script.write_text(SLEEPING_FLOW, encoding="utf-8")
    flow = subprocess.Popen([sys.executable, str(script)], cwd=REPO, env=_env(tmp_path), stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    server = None
    try:
        assert flow.stdout is not None
        for line in flow.stdout:
            if line.startswith("SERVER"):
                server = int(line.split()[1])
            if line.startswith("FLOW RUNNING"):
                break
        assert server is not None and alive(server), "the flow did not start under its own server"
        assert _servers_of(flow.pid) == [server]
        flow.send_signal(signal.SIGKILL)
        flow.wait()
        deadline = time.monotonic() + 20
        while alive(server) and time.monotonic() < deadline:
            time.sleep(0.25)
        assert not alive(server), "the temporary server outlived its killed flow process"
    finally:
        flow.kill()
        if server is not None and alive(server):
            os.kill(server, signal.SIGKILL)


@pytest.mark.skipif(not Path("/proc/self/cmdline").exists(), reason="needs Linux /proc")
def test_a_flow_command_line_leaves_no_server_behind(tmp_path: Path) -> None:
    (tmp_path / "project" / "data" / "inbox").mkdir(parents=True)  # a project to ingest into
    run = subprocess.Popen([sys.executable, "-m", "flows.ingest", "--root", str(tmp_path / "project"),
                            "--no-pipeline"], cwd=REPO, env=_env(tmp_path), stdout=subprocess.PIPE,
                           stderr=subprocess.STDOUT, text=True)
    output, _ = run.communicate(timeout=300)
    assert run.returncode == 0, output
    assert "nothing new" in output
    assert "Starting temporary server" not in output, "Prefect started its own, unguarded server"
    assert _servers_of(run.pid) == []


#: reads, through a fresh guarded server on the same database, the last flow run's state and log lines
READ_LAST_RUN = """
import asyncio
from prefect.client.orchestration import get_client
from prefect.client.schemas.filters import LogFilter, LogFilterFlowRunId
from prefect.client.schemas.sorting import FlowRunSort, LogSort
from flows.api_server import api_session

async def read():
    async with get_client() as client:
        run, = await client.read_flow_runs(sort=FlowRunSort.START_TIME_DESC, limit=1)
        logs = await client.read_logs(LogFilter(flow_run_id=LogFilterFlowRunId(any_=[run.id])),
                                      sort=LogSort.TIMESTAMP_ASC)
        print(run.state.type.value)
        for line in logs:
            print(line.message)

with api_session():
    asyncio.run(read())
"""


@pytest.mark.skipif(not Path("/proc/self/cmdline").exists(), reason="needs Linux /proc")
def test_a_flow_command_line_delivers_its_last_logs_before_its_server_stops(tmp_path: Path) -> None:
    (tmp_path / "project" / "data" / "inbox").mkdir(parents=True)  # a project to ingest into
    run = subprocess.run([sys.executable, "-m", "flows.ingest", "--root", str(tmp_path / "project"), "--no-pipeline"],
                         cwd=REPO, env=_env(tmp_path), capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    for failure in ("Error logging to API", "All connection attempts failed", "Unable to connect",
                    "failed to process item", "Error flushing", "Traceback"):
        assert failure not in run.stderr, run.stderr
    script = tmp_path / "read_last_run.py"
    script.write_text(READ_LAST_RUN, encoding="utf-8")
    read = subprocess.run([sys.executable, str(script)], cwd=REPO, env=_env(tmp_path), capture_output=True,
                          text=True, timeout=300)
    assert read.returncode == 0, read.stderr
    state, *messages = read.stdout.splitlines()
    assert state == "COMPLETED"
    assert messages[-1] == "Finished in state Completed()", messages  # the run's very last line arrived
    assert any(m.startswith("nothing new in") for m in messages)


def test_a_configured_api_url_is_used_and_nothing_is_started() -> None:
    with temporary_settings(updates={PREFECT_API_URL: "http://127.0.0.1:9/api"}), api_session() as url:
        assert url == "http://127.0.0.1:9/api"
