"""Which process runs each flow run, so that a run whose process was killed does not stay RUNNING.

A flow process killed with SIGKILL cannot report its end, and its flow run would stay RUNNING for
ever. Each flow therefore claims its run first (:func:`claim`: ``infrastructure_pid`` =
``host:pid``, the form Prefect's runner uses), and every flow session on a temporary server
(``flows/api_server.py``) starts with :func:`crash_orphans`: a RUNNING run claimed on this host by a
process that no longer exists becomes CRASHED.
"""

from __future__ import annotations

import logging
import os
import socket

import httpx

log = logging.getLogger("ucfnet")

#: the state message of a run marked crashed because its process is gone
ORPHAN_MESSAGE = "its process {pid} ended without reporting (killed?); marked crashed by a later flow session"


def _this_host() -> str:
    return socket.gethostname()


def claim() -> None:
    """Record this process as the running flow run's process (call first thing in a flow). Mere
    bookkeeping: an API that refuses it is logged, and the flow goes on."""
    from prefect.client.orchestration import get_client
    from prefect.runtime import flow_run

    try:
        with get_client(sync_client=True) as client:
            client.update_flow_run(flow_run.id, infrastructure_pid=f"{_this_host()}:{os.getpid()}")
    except httpx.HTTPError as error:
        log.warning("could not record this process as flow run %s's: %s", flow_run.id, error)


def _gone(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    except PermissionError:
        return False
    return False


def _orphan_pid(infrastructure_pid: str | None) -> int | None:
    """The pid of a claim made on this host by a process that no longer exists, else None."""
    host, _, pid = (infrastructure_pid or "").rpartition(":")
    if host != _this_host() or not pid.isdigit() or not _gone(int(pid)):
        return None
    return int(pid)


def crash_orphans() -> list[str]:
    """Mark CRASHED every RUNNING flow run whose claiming process on this host is gone; returns
    the names of the runs marked."""
    from prefect.client.orchestration import get_client
    from prefect.client.schemas.filters import FlowRunFilter, FlowRunFilterState, FlowRunFilterStateType
    from prefect.client.schemas.objects import StateType
    from prefect.states import Crashed

    running = FlowRunFilter(state=FlowRunFilterState(type=FlowRunFilterStateType(any_=[StateType.RUNNING])))
    marked = []
    with get_client(sync_client=True) as client:
        for run in client.read_flow_runs(flow_run_filter=running):
            pid = _orphan_pid(run.infrastructure_pid)
            if pid is not None:
                client.set_flow_run_state(run.id, Crashed(message=ORPHAN_MESSAGE.format(pid=pid)), force=True)
                marked.append(run.name)
    return marked
