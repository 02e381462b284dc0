"""The DVC side of the flows: the stage graph as DVC sees it, and running ``dvc`` with live output.

Named ``dvc_stages`` (not ``dvc``) so that running a flow file as a script, which puts ``flows/``
first on ``sys.path``, can never shadow the ``dvc`` package.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

import networkx as nx

from ucfnet.errors import UCFNetError
from ucfnet.runtime.lifetime import set_parent_death_signal

#: what ``dvc repro`` prints for a stage whose deps, params and outs are unchanged
SKIPPED_MARK = "didn't change, skipping"


class StageFailedError(UCFNetError, RuntimeError):
    """A DVC stage (or the DVC project itself) failed; the message names the stage."""


def stage_graph(root: str | os.PathLike[str]) -> nx.DiGraph:
    """Stages with a command, by DVC address (``prepare``, ``predict@r1``, ``sub/dvc.yaml:x``),
    with an edge from each stage to every stage that depends on it.

    The graph comes from DVC's own index, so ``foreach``/``matrix`` stages appear expanded and
    dependencies through outputs are resolved exactly as ``dvc repro`` resolves them.
    """
    from dvc.exceptions import DvcException
    from dvc.repo import Repo

    try:
        with Repo(os.fspath(root)) as repo:
            index = repo.index
            declared = [stage for stage in index.stages if getattr(stage, "cmd", None)]
            graph = nx.DiGraph()
            names = {stage: _address(stage, repo.root_dir) for stage in declared}
            for position, stage in enumerate(declared):
                graph.add_node(names[stage], position=position)
            for dependent, dependency in index.graph.edges:  # DVC points from a stage to its deps
                if dependent in names and dependency in names:
                    graph.add_edge(names[dependency], names[dependent])
    except DvcException as error:
        raise StageFailedError(f"DVC project {root}: cannot read the stage graph ({error})") from error
    return graph


def _address(stage, root_dir: str) -> str:
    # ``stage.addressing`` is relative to the working directory; ours is relative to the project,
    # which is what ``dvc repro`` run in the project root expects.
    dvcfile = os.path.relpath(stage.dvcfile.path, root_dir)
    return stage.name if dvcfile == "dvc.yaml" else f"{Path(dvcfile).as_posix()}:{stage.name}"


def stage_order(root: str | os.PathLike[str], targets: Sequence[str] | None = None) -> list[str]:
    """Stages in an order ``dvc repro`` could run them: dependencies first, ties in the order
    dvc.yaml declares them. ``targets`` limits the run to those stages and everything upstream."""
    graph = stage_graph(root)
    if targets:
        unknown = [t for t in targets if t not in graph]
        if unknown:
            raise StageFailedError(
                f"DVC project {root}: unknown stage(s) {', '.join(unknown)} (known: {', '.join(graph)})"
            )
        keep = set(targets).union(*(nx.ancestors(graph, t) for t in targets))
        graph = graph.subgraph(keep)
    return list(nx.lexicographical_topological_sort(graph, key=lambda s: graph.nodes[s]["position"]))


def dvc_command() -> list[str]:
    """``dvc`` from the running interpreter's environment (works without an activated venv), in a
    process that dies with this one (``ucfnet/runtime/tethered.py``)."""
    return [sys.executable, "-m", "ucfnet.runtime.tethered", "dvc"]


def run_dvc(args: Sequence[str], root: str | os.PathLike[str], emit: Callable[[str], None]) -> tuple[int, list[str]]:
    """Run ``dvc ARGS`` in ``root``, passing each output line to ``emit`` as it arrives.

    Returns the exit code and the lines (stderr is merged into stdout so they keep their order).
    DVC gets SIGTERM when this process dies, even by SIGKILL (the kernel's parent-death signal, and
    a thread of DVC's process that watches its parent), and its stage in turn
    (``ucfnet/runtime/lifetime.py``): a killed flow leaves no ``dvc repro`` running.
    """
    env = {**os.environ, "DVC_NO_ANALYTICS": "1", "PYTHONUNBUFFERED": "1"}
    lines: list[str] = []
    with subprocess.Popen(
        [*dvc_command(), *args], cwd=Path(root), env=env, stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT, text=True, errors="replace", bufsize=1, preexec_fn=set_parent_death_signal,
    ) as process:
        for line in process.stdout or ():
            line = line.rstrip("\n")
            lines.append(line)
            if line.strip():
                emit(line)
        code = process.wait()
    return code, lines


def stale_stages(root: str | os.PathLike[str]) -> list[str]:
    """Stages ``dvc status`` reports as changed (deps, params, outs or the command), in its order.

    A run killed midway leaves the project stale with nothing new in the inbox; a scheduled run
    uses this to resume it.
    """
    code, lines = run_dvc(["status", "--json"], root, lambda line: None)
    # stderr is merged in: warnings may surround the one JSON line
    candidates = [line for line in lines if line.lstrip().startswith("{")]
    try:
        status = json.loads(candidates[-1]) if candidates else None
    except json.JSONDecodeError:
        status = None
    if code != 0 or not isinstance(status, dict):
        raise StageFailedError(f"DVC project {root}: `dvc status --json` failed (exit {code}): "
                               f"{' '.join(lines)[-400:]}")
    return list(status)
