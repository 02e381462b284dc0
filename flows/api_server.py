"""A temporary Prefect API server that dies with the process that started it.

Without ``PREFECT_API_URL``, Prefect starts its own temporary server (uvicorn) for a flow run and
stops it at interpreter exit. A flow process killed with SIGKILL never reaches that exit, and
its server keeps running with parent 1. The flows' command lines therefore start the server
themselves, through :func:`api_session`: the same Prefect application on the same database, in a
child process that watches its parent and shuts down as soon as the parent is gone (however it
ended). With ``PREFECT_API_URL`` set (a long-lived ``prefect server start``, docs/prefect.md)
the session uses that server and starts nothing.

The child is this module run as a script: ``python -m flows.api_server --port P --parent PID``.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
from prefect.settings import PREFECT_API_URL, temporary_settings

#: seconds between the child's checks that its parent still lives
PARENT_POLL_SECONDS = 0.5
#: seconds the child's graceful shutdown may take before it exits hard
SHUTDOWN_GRACE_SECONDS = 5.0
#: seconds to wait for the server to answer /health (SQLite migrations on first start)
STARTUP_TIMEOUT_SECONDS = 120.0

REPO_ROOT = Path(__file__).resolve().parents[1]


class ServerStartError(RuntimeError):
    """The temporary Prefect server exited or did not answer in time."""


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on right now."""
    with contextlib.closing(socket.socket(socket.AF_INET, socket.SOCK_STREAM)) as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def _wait_healthy(process: subprocess.Popen[bytes], api_url: str, timeout: float) -> None:
    deadline = time.monotonic() + timeout
    with httpx.Client(timeout=2.0) as client:
        while time.monotonic() < deadline:
            if process.poll() is not None:
                raise ServerStartError(f"the temporary Prefect server exited with code {process.returncode}")
            with contextlib.suppress(httpx.HTTPError):
                if client.get(f"{api_url}/health").status_code == 200:
                    return
            time.sleep(0.2)
    raise ServerStartError(f"the temporary Prefect server did not answer {api_url}/health within {timeout:.0f} s")


def _stop(process: subprocess.Popen[bytes]) -> None:
    if process.poll() is None:
        process.terminate()
        try:
            process.wait(timeout=SHUTDOWN_GRACE_SECONDS + 2)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()


@contextlib.contextmanager
def guarded_server(timeout: float = STARTUP_TIMEOUT_SECONDS) -> Iterator[tuple[str, int]]:
    """Start the temporary server; yield its API URL and process id; stop it on exit."""
    port = free_port()
    command = [sys.executable, "-m", "flows.api_server", "--port", str(port), "--parent", str(os.getpid())]
    env = {**os.environ, "PREFECT_UI_ENABLED": "false", "PREFECT_SERVER_ANALYTICS_ENABLED": "false"}
    process = subprocess.Popen(command, cwd=REPO_ROOT, env=env)
    try:
        api_url = f"http://127.0.0.1:{port}/api"
        _wait_healthy(process, api_url, timeout)
        yield api_url, process.pid
    finally:
        _stop(process)


@contextlib.contextmanager
def api_session() -> Iterator[str]:
    """The Prefect API for this process's flow runs: ``PREFECT_API_URL`` when it is set, else a
    guarded temporary server (see the module docstring). Yields the API URL."""
    configured = PREFECT_API_URL.value()
    if configured:
        yield configured
        return
    with guarded_server() as (api_url, _pid), temporary_settings(updates={PREFECT_API_URL: api_url}):
        os.environ["PREFECT_API_URL"] = api_url
        try:
            yield api_url
        finally:
            os.environ.pop("PREFECT_API_URL", None)


def _watch_parent(parent: int) -> None:
    """Shut this server down once ``parent`` is no longer its parent (it died; we were re-parented)."""
    while os.getppid() == parent:
        time.sleep(PARENT_POLL_SECONDS)
    os.kill(os.getpid(), signal.SIGTERM)
    time.sleep(SHUTDOWN_GRACE_SECONDS)
    os._exit(1)


def main(argv: list[str] | None = None) -> None:
    """The child: serve Prefect's API on 127.0.0.1 until the parent process is gone."""
    import uvicorn
    from prefect.server.api.server import create_app

    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--port", type=int, required=True)
    parser.add_argument("--parent", type=int, required=True, help="process id whose death stops the server")
    args = parser.parse_args(argv)
    if os.getppid() != args.parent:
        raise SystemExit(f"api_server: parent {args.parent} is already gone")
    threading.Thread(target=_watch_parent, args=(args.parent,), daemon=True, name="watch-parent").start()
    uvicorn.run(create_app(ephemeral=True, final=True), host="127.0.0.1", port=args.port, log_level="error",
                lifespan="on")


if __name__ == "__main__":
    main()
