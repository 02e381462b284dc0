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
import logging
import os
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
from prefect.settings import PREFECT_API_URL, temporary_settings

from flows.api_watch import watching
from flows.run_records import crash_orphans
from ucfnet.runtime.lifetime import watch_parent

#: seconds the child's graceful shutdown may take before it exits hard
SHUTDOWN_GRACE_SECONDS = 5.0
#: seconds to wait for the server to answer /health (SQLite migrations on first start)
STARTUP_TIMEOUT_SECONDS = 120.0
#: seconds the queued events and logs may take to reach the server before it stops
FLUSH_TIMEOUT_SECONDS = 30.0
#: seconds the stopping server gives its services to handle the events already received
SETTLE_TIMEOUT_SECONDS = 3.0

REPO_ROOT = Path(__file__).resolve().parents[1]

log = logging.getLogger("ucfnet")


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
    # Its own session: a Ctrl-C at the terminal (SIGINT to the foreground group) reaches the flow
    # process alone, which still needs the server to pause its schedules and flush its logs.
    process = subprocess.Popen(command, cwd=REPO_ROOT, env=env, start_new_session=True)
    try:
        api_url = f"http://127.0.0.1:{port}/api"
        _wait_healthy(process, api_url, timeout)
        yield api_url, process.pid
    finally:
        _stop(process)


def flush_to_api(timeout: float = FLUSH_TIMEOUT_SECONDS) -> None:
    """Send the events and log lines still queued in this process to the API, waiting up to
    ``timeout`` seconds for each queue. Prefect does this at interpreter exit, too late for a
    temporary server stopped before then: its last lines would fail with "All connection attempts
    failed". Events go first, as the engine's own messages about them are logs."""
    from prefect.events.worker import EventsWorker
    from prefect.logging.handlers import APILogWorker

    EventsWorker.drain_all(timeout=timeout)
    APILogWorker.drain_all(timeout=timeout)


@contextlib.contextmanager
def api_session() -> Iterator[str]:
    """The Prefect API for this process's flow runs: ``PREFECT_API_URL`` when it is set, else a
    guarded temporary server (see the module docstring) that stops only after this process's
    events and logs reached it. On a temporary server, runs left RUNNING by a killed flow process
    are first marked crashed (:func:`flows.run_records.crash_orphans`), on a configured server too, and
the API is watched (:mod:`flows.api_watch`) so that a lost server ends the command line in one
line. Yields the API URL."""
    configured = PREFECT_API_URL.value()
    if configured:
        _mark_orphans()
        with watching(configured):
            yield configured
        return
    with guarded_server() as (api_url, _pid), temporary_settings(updates={PREFECT_API_URL: api_url}):
        os.environ["PREFECT_API_URL"] = api_url
        try:
            _mark_orphans()
            with watching(api_url):
                yield api_url
        finally:
            flush_to_api()
            os.environ.pop("PREFECT_API_URL", None)


def _mark_orphans() -> None:
    """Mark crashed the runs that killed (or API-less) processes of this host left RUNNING."""
    try:
        for name in crash_orphans():
            log.warning("flow run %s was left RUNNING by a process that is gone: marked crashed", name)
    except httpx.HTTPError as error:
        log.warning("could not look for flow runs left RUNNING: %s", error)


def _backlog() -> int:
    """Messages received by the server's in-memory broker that its services have not taken yet."""
    from prefect.server.utilities.messaging.memory import Topic

    return sum(sub._queue.qsize() + sub._retry.qsize()
               for topic in list(Topic._topics.values()) for sub in list(topic._subscriptions))


async def _settle(timeout: float = SETTLE_TIMEOUT_SECONDS, quiet: float = 0.3) -> None:
    """Wait (up to ``timeout``) until the broker has been empty for ``quiet`` seconds, so stopping the
    services does not cancel them mid-write ("Error flushing 1 events" from the task run recorder)."""
    import asyncio

    deadline, empty_since = time.monotonic() + timeout, None
    while time.monotonic() < deadline:
        now = time.monotonic()
        empty_since = (empty_since or now) if _backlog() == 0 else None
        if empty_since is not None and now - empty_since >= quiet:
            return
        await asyncio.sleep(0.05)


def _settling_server(config: Any) -> Any:
    """A uvicorn server that lets the services finish their backlog before it shuts them down."""
    import uvicorn

    class SettlingServer(uvicorn.Server):
        async def shutdown(self, sockets: Any = None) -> None:
            await _settle()
            await super().shutdown(sockets)

    return SettlingServer(config)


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
    watch_parent(args.parent, grace=SHUTDOWN_GRACE_SECONDS)  # shut down once the parent is gone
    config = uvicorn.Config(create_app(ephemeral=True, final=True), host="127.0.0.1", port=args.port,
                            log_level="error", lifespan="on")
    _settling_server(config).run()


if __name__ == "__main__":
    main()
