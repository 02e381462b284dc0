"""A stage process's lifetime: it dies with the process that started it, and one copy runs at a time.

A ``dvc repro`` (or a pipeline flow) killed with SIGKILL cannot stop its stage, which would keep
training with parent 1 while the next ``dvc repro`` starts a second copy into the same ``runs/``
folder. :func:`die_with_parent` asks Linux to send SIGTERM to this process when its parent dies
(``prctl(PR_SET_PDEATHSIG)``; the signal survives ``exec``, so a launcher may set it for the command
it starts) and also watches its launcher (:func:`watch_parent`: a thread that sends the same SIGTERM
once the process, or a shell between it and its launcher, has been re-parented). The watch is what
covers a shell in between: DVC runs a stage's ``cmd`` with ``$SHELL -c``, and a shell that does not
``exec`` its one command (dash, Debian's ``/bin/sh``) stays the stage's parent, alive, when ``dvc
repro`` is killed; the kernel's signal goes to the shell, which has not asked for one.
:func:`hold_stage_lock` takes an exclusive ``flock`` per stage, so a second copy fails at once naming
the stage and the holder. The kernel's parts are no-ops where the OS lacks them; the watch works
wherever ``getppid`` and ``/proc`` do.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import errno
import os
import signal
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

from ucfnet.errors import StageBusyError

#: ``PR_SET_PDEATHSIG`` of <linux/prctl.h>
_PR_SET_PDEATHSIG = 1


def _load_prctl() -> Callable[..., int] | None:
    if not sys.platform.startswith("linux"):
        return None
    try:
        return ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True).prctl
    except (OSError, AttributeError):
        return None


# Resolved once, at import: a ``preexec_fn`` runs between fork and exec, where loading a library is unsafe.
_PRCTL = _load_prctl()

#: how often a watching thread checks that its process still has the parent that started it
PARENT_POLL_SECONDS = 0.5

#: the stage locks this process holds, by lock file (the open files keep the ``flock``)
_HELD: dict[str, int] = {}


def set_parent_death_signal(signum: int = signal.SIGTERM) -> bool:
    """Ask the kernel to send ``signum`` to this process when its parent thread ends. Safe as a
    ``subprocess`` ``preexec_fn``. Returns whether the OS supports it."""
    return _PRCTL is not None and _PRCTL(_PR_SET_PDEATHSIG, signum, 0, 0, 0) == 0


#: command names of shells that a launcher may leave between itself and the command it starts
SHELLS = frozenset({"sh", "dash", "bash", "zsh", "ksh", "mksh", "ash", "fish", "busybox"})


def _parent_of(pid: int) -> int | None:
    """``pid``'s parent from ``/proc``; None once it is gone (or ``/proc`` is not there)."""
    try:
        return int(Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[1])
    except (OSError, IndexError, ValueError):
        return None


def _name_of(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/comm").read_text().strip()
    except OSError:
        return ""


def launcher_chain(parent: int) -> list[tuple[int, int]]:
    """The ``(pid, its parent)`` links from this process up to its launcher: this process and
    ``parent``, then, while the parent is a shell (:data:`SHELLS`), the shell and the shell's parent."""
    chain = [(os.getpid(), parent)]
    while _name_of(chain[-1][1]) in SHELLS:
        shell = chain[-1][1]
        above = _parent_of(shell)
        if above is None or above <= 1:
            break
        chain.append((shell, above))
    return chain


def _still_launched(chain: list[tuple[int, int]]) -> bool:
    (_, parent), *shells = chain
    return os.getppid() == parent and all(_parent_of(pid) == above for pid, above in shells)


def watch_parent(parent: int, grace: float | None = None) -> threading.Thread:
    """Send SIGTERM to this process once ``parent`` is no longer its parent (it died and the process
    was re-parented), or a shell in between lost its own parent (:func:`launcher_chain`), from a
    daemon thread polling ``getppid`` and ``/proc``; with ``grace``, end the process with
    ``os._exit(1)`` that many seconds later if SIGTERM did not. Returns the (started) thread."""
    chain = launcher_chain(parent)

    def watch() -> None:
        while _still_launched(chain):
            time.sleep(PARENT_POLL_SECONDS)
        os.kill(os.getpid(), signal.SIGTERM)
        if grace is not None:
            time.sleep(grace)
            os._exit(1)

    thread = threading.Thread(target=watch, daemon=True, name="watch-parent")
    thread.start()
    return thread


def die_with_parent(grace: float | None = None) -> None:
    """SIGTERM this process when its parent dies, by the kernel's parent-death signal and by
    :func:`watch_parent` (``grace`` as there); exit at once if the parent is already gone (it died
    before the request took effect, so no signal will ever come). A process whose parent is init
    (1) from the start has no parent to outlive."""
    parent = os.getppid()
    if parent == 1:
        return
    set_parent_death_signal()
    if os.getppid() != parent:
        raise SystemExit(128 + signal.SIGTERM)
    watch_parent(parent, grace)


def lock_path(locks: Path, stage: str) -> Path:
    """The lock file of ``stage`` (a DVC address such as ``predict@r1``) under ``locks``."""
    return locks / f"{stage.replace('/', '_').replace(':', '_')}.lock"


def hold_stage_lock(locks: Path, stage: str) -> Path:
    """Hold ``stage``'s lock for the rest of this process (the kernel drops it when the process ends,
    however it ends). Raises :class:`StageBusyError` naming the stage and the holder's pid when
    another process holds it. Returns the lock file."""
    import fcntl

    path = lock_path(locks, stage)
    if str(path.absolute()) in _HELD:
        return path
    locks.mkdir(parents=True, exist_ok=True)
    descriptor = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        fcntl.flock(descriptor, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError as error:
        os.close(descriptor)
        if error.errno not in (errno.EAGAIN, errno.EACCES):
            raise
        raise StageBusyError(f"stage {stage} is already running (pid {_holder(path)}, lock {path});"
                             " wait for it to end or stop that process first") from None
    os.ftruncate(descriptor, 0)
    os.write(descriptor, f"{os.getpid()}\n".encode())
    _HELD[str(path.absolute())] = descriptor
    return path


def _holder(path: Path) -> str:
    with contextlib.suppress(OSError):
        return path.read_text(encoding="utf-8").strip() or "unknown"
    return "unknown"
