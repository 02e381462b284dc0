"""Processes seen through ``/proc``, for the tests that kill a parent and look for what outlived it."""

from __future__ import annotations

import signal
from pathlib import Path


def alive(pid: int) -> bool:
    """Whether ``pid`` runs (a zombie, dead and not yet reaped, does not)."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().split()[2] != "Z"
    except OSError:
        return False


def parent_of(pid: int) -> int:
    """``pid``'s parent, or -1 once it is gone."""
    try:
        return int(Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[1])
    except (OSError, IndexError, ValueError):
        return -1


def ctrl_c_as_at_a_terminal() -> None:
    """A ``preexec_fn``: SIGINT's default disposition, which a command started at a terminal has. A
    shell without job control starts a ``&`` command with SIGINT ignored, its children inherit that,
    and Python then installs no KeyboardInterrupt handler: a test that presses Ctrl-C would hang."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)
