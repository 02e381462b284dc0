"""How the flows' command lines end on a fault: one line on stderr and exit code 2, no traceback.

A user's error (a params typo, a folder that cannot be written, a stage or DVC refusing) reaches
the command line as a :class:`~ucfnet.errors.UCFNetError` or an ``OSError``; the flow run itself
is already marked failed in Prefect with its full record. What the person at the terminal needs
is the reason, once.
"""

from __future__ import annotations

import logging
import sys
from collections.abc import Callable
from pathlib import Path

from ucfnet.cli import os_error_line
from ucfnet.errors import UCFNetError


class _NoUserErrorTraceback(logging.Formatter):
    """A console formatter that leaves out the traceback of a user's error (a :class:`UCFNetError`:
    its message says it all); the API's copy of the record keeps it."""

    def __init__(self, inner: logging.Formatter) -> None:
        super().__init__()
        self.inner = inner

    def format(self, record: logging.LogRecord) -> str:
        if record.exc_info and isinstance(record.exc_info[1], UCFNetError):
            record = logging.makeLogRecord({**record.__dict__, "exc_info": None, "exc_text": None})
        return self.inner.format(record)


def quiet_user_error_tracebacks() -> None:
    """Prefect's console handler prints a failed task's and flow's traceback: not for a user's error."""
    from prefect.logging.handlers import PrefectConsoleHandler

    for handler in logging.getLogger().handlers:
        if isinstance(handler, PrefectConsoleHandler) and not isinstance(handler.formatter, _NoUserErrorTraceback):
            handler.setFormatter(_NoUserErrorTraceback(handler.formatter or logging.Formatter()))


def run_with_one_line_errors(program: str, run: Callable[[], object]) -> None:
    """Run ``run``; a :class:`UCFNetError` or ``OSError`` becomes ``PROGRAM: error: REASON`` and exit 2.

    A multi-line reason (a failed stage's last output lines) keeps its lines: they are the reason.
    Prefect's console shows no traceback of a user's error (:func:`quiet_user_error_tracebacks`).
    """
    quiet_user_error_tracebacks()
    try:
        run()
    except UCFNetError as error:
        print(f"{program}: error: {error}", file=sys.stderr)
        raise SystemExit(2) from None
    except OSError as error:
        print(f"{program}: error: {os_error_line(error)}", file=sys.stderr)
        raise SystemExit(2) from None


def check_params(root: str) -> None:
    """Validate ``root/params.yaml`` (when there is one) before any server starts: a typo is one line."""
    from ucfnet.config import load_params

    path = Path(root) / "params.yaml"
    if path.is_file():
        load_params(path)


def check_writable(folder: Path) -> None:
    """Refuse a folder this process cannot write in (a read-only checkout), before any server starts:
    a file is created there and removed at once (permission bits do not say it for root or a
    read-only mount)."""
    import tempfile

    try:
        with tempfile.TemporaryFile(dir=folder, prefix=".ucfnet-write-check-"):
            pass
    except OSError as error:
        raise OSError(error.errno, f"cannot write here ({error.strerror}); the flow writes its records and"
                                   " outputs in the project", str(folder)) from None
