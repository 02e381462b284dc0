"""``python -m ucfnet.runtime.tethered MODULE [ARG ...]``: run a module's command line (as
``python -m MODULE ARG ...`` would) in a process that gets SIGTERM when its parent dies.

The pipeline flow starts ``dvc repro`` this way, so a flow killed with SIGKILL leaves no ``dvc repro``
running, and with it no stage (``ucfnet/runtime/lifetime.py``). A module that handles SIGTERM
itself is left to do so; Python's default ends the process.
"""

from __future__ import annotations

import runpy
import sys

from ucfnet.runtime.lifetime import die_with_parent


def main(argv: list[str] | None = None) -> None:
    """Tie this process to its parent, then run ``argv[0]`` as ``__main__`` with ``argv[1:]``."""
    argv = sys.argv[1:] if argv is None else argv
    if not argv:
        raise SystemExit("usage: python -m ucfnet.runtime.tethered MODULE [ARG ...]")
    die_with_parent()
    sys.argv = list(argv)
    runpy.run_module(argv[0], run_name="__main__", alter_sys=True)


if __name__ == "__main__":
    main()
