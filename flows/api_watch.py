"""Whether the Prefect API of this flow session still answers, so that a lost server ends the
command line in one line instead of minutes of retries.

:func:`watching` (entered by :func:`flows.api_server.api_session`) polls ``/health`` from a
daemon thread. Once the API has failed to answer for :data:`LOST_AFTER_SECONDS`, :func:`lost`
is true, and a flow checks it between its units of work: :func:`end_if_lost` prints what
finished and what did not, names ``dvc status`` as the way to check, and ends the process at
once with exit code 2 (Prefect's engine would otherwise retry its state reports and queued
events for minutes). The next session against that server marks the run CRASHED
(:func:`flows.run_records.crash_orphans`).
"""

from __future__ import annotations

import contextlib
import os
import sys
import threading
import time
from collections.abc import Iterator, Sequence

import httpx

#: seconds between two health checks
POLL_SECONDS = 2.0
#: seconds without an answer after which the API counts as lost
LOST_AFTER_SECONDS = 10.0

_state: dict[str, object] = {"url": None, "failing_since": None}
_lock = threading.Lock()


def _poll(url: str, stop: threading.Event) -> None:
    with httpx.Client(timeout=POLL_SECONDS) as client:
        while not stop.is_set():
            try:
                answered = client.get(f"{url}/health").status_code == 200
            except httpx.HTTPError:
                answered = False
            with _lock:
                if answered:
                    _state["failing_since"] = None
                elif _state["failing_since"] is None:
                    _state["failing_since"] = time.monotonic()
            stop.wait(POLL_SECONDS)


@contextlib.contextmanager
def watching(url: str) -> Iterator[None]:
    """Watch the API at ``url`` for the duration of the block."""
    stop = threading.Event()
    with _lock:
        _state.update(url=url, failing_since=None)
    thread = threading.Thread(target=_poll, args=(url, stop), name="prefect-api-watch", daemon=True)
    thread.start()
    try:
        yield
    finally:
        stop.set()
        with _lock:
            _state.update(url=None, failing_since=None)


def lost() -> bool:
    """Whether the watched API has not answered for :data:`LOST_AFTER_SECONDS`."""
    with _lock:
        since = _state["failing_since"]
    return since is not None and time.monotonic() - float(since) >= LOST_AFTER_SECONDS


def end_if_lost(program: str, finished: Sequence[str], not_run: Sequence[str], root: str) -> None:
    """When the API is lost: one line on stderr (the API, what finished, what did not, how to
    check) and exit code 2 at once, without Prefect's retries."""
    if not lost():
        return
    done = ", ".join(finished) or "nothing"
    rest = f"; not run: {', '.join(not_run)}" if not_run else ""
    print(f"{program}: error: the Prefect API at {_state['url']} stopped answering; finished: {done}{rest};"
          f" DVC has every finished stage's outputs: check with `dvc status` in {root}, run again to go on",
          file=sys.stderr, flush=True)
    sys.stdout.flush()
    os._exit(2)
