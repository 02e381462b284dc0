"""Which claims name a process that is gone (the end to end case, a SIGKILLed pipeline flow marked
crashed by the next session, is in test_flows_pipeline.py)."""

from __future__ import annotations

import os
import socket
import subprocess
import sys

from flows.run_records import _orphan_pid


def test_only_a_claim_of_this_host_by_a_dead_process_is_an_orphan() -> None:
    host = socket.gethostname()
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    assert _orphan_pid(f"{host}:{dead.pid}") == dead.pid
    assert _orphan_pid(f"{host}:{os.getpid()}") is None  # alive
    assert _orphan_pid(f"elsewhere-{host}:{dead.pid}") is None  # another machine's process: not ours to judge
    assert _orphan_pid(None) is None and _orphan_pid("") is None and _orphan_pid(f"{host}:abc") is None
