"""A stage never outlives a killed parent, and a second copy of a running stage fails at once.

Found as: SIGKILL of ``dvc repro`` left its stage training with parent 1, and the next ``dvc repro``
started a second copy into the same ``runs/`` folder."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path
from typing import IO

import pytest
from processes import alive, parent_of

REPO = Path(__file__).resolve().parents[2]

STAGE = textwrap.dedent(
    """
    import sys, time
    from pathlib import Path
    import ucfnet.runtime.lifetime as lifetime
    from ucfnet.io.atomic import atomic_directory
    from ucfnet.runtime.stage import run_stage, start_stage

    if "--no-kernel-signal" in sys.argv:
        lifetime._PRCTL = None  # the parent watch alone, as where the kernel's signal never comes

    def main():
        start_stage("pretrain", params_path=sys.argv[1])
        with atomic_directory(Path("runs/pretrain")) as tmp:
            (tmp / "model.pt").write_bytes(b"half-written")
            print("training", flush=True)
            time.sleep(120)

    run_stage(main)
    """
)

#: stands in for ``dvc repro``: starts the stage, says its pid, waits
PARENT = textwrap.dedent(
    """
    import subprocess, sys
    child = subprocess.Popen([sys.executable, "stage.py", *sys.argv[1:]])
    print(child.pid, flush=True)
    child.wait()
    """
)

#: stands in for the pipeline flow: starts ``dvc repro`` tethered from a worker thread, as a Prefect
#: task does, says its pid, waits
FLOW = textwrap.dedent(
    """
    import subprocess, sys, threading
    from ucfnet.runtime.lifetime import set_parent_death_signal

    kernel = "--no-kernel-signal" not in sys.argv
    tether = ("import sys, ucfnet.runtime.lifetime as lifetime; lifetime._PRCTL = lifetime._PRCTL if "
              + repr(kernel) + " else None; from ucfnet.runtime.tethered import main; main()")

    def run():
        child = subprocess.Popen([sys.executable, "-c", tether, "dvc", "repro"],
                                 preexec_fn=set_parent_death_signal if kernel else None)
        print(child.pid, flush=True)
        child.wait()

    worker = threading.Thread(target=run)
    worker.start()
    worker.join()
    """
)

linux_only = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux's")


def _project(tmp_path: Path) -> dict[str, str]:
    (tmp_path / "stage.py").write_text(STAGE, encoding="utf-8")
    (tmp_path / "parent.py").write_text(PARENT, encoding="utf-8")
    (tmp_path / "flow.py").write_text(FLOW, encoding="utf-8")
    return {**os.environ, "PYTHONPATH": str(REPO), "OMP_NUM_THREADS": "1"}


def _start(tmp_path: Path, env: dict[str, str], script: str, *args: str) -> subprocess.Popen[str]:
    return subprocess.Popen([sys.executable, script, str(REPO / "params.yaml"), *args], cwd=tmp_path, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


KERNEL_SIGNAL = pytest.mark.parametrize("args", [(), ("--no-kernel-signal",)], ids=["kernel-signal", "watch-only"])


@linux_only
@KERNEL_SIGNAL
def test_sigkill_of_the_parent_stops_the_stage_and_unwinds_it(tmp_path: Path, args: tuple[str, ...]) -> None:
    parent = _start(tmp_path, _project(tmp_path), "parent.py", *args)
    assert parent.stdout is not None
    stage = int(parent.stdout.readline())
    try:
        assert parent.stdout.readline().strip() == "training"
        os.kill(parent.pid, signal.SIGKILL)
        parent.wait()
        deadline = time.monotonic() + 30
        while alive(stage) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not alive(stage), "the stage outlived its killed parent"
        runs = tmp_path / "runs"
        assert sorted(p.name for p in runs.iterdir()) == [".locks"]  # SIGTERM unwound: no .pretrain.* left
    finally:
        if alive(stage):
            os.kill(stage, signal.SIGKILL)


@linux_only
def test_a_second_copy_of_a_running_stage_fails_naming_the_stage_and_holder(tmp_path: Path) -> None:
    env = _project(tmp_path)
    first = _start(tmp_path, env, "stage.py")
    try:
        assert first.stdout is not None and first.stdout.readline().strip() == "training"
        second = _start(tmp_path, env, "stage.py")
        out, err = second.communicate(timeout=120)
        assert second.returncode == 2 and out == ""
        assert err.strip().splitlines() == [
            f"error: stage pretrain is already running (pid {first.pid}, lock runs/.locks/pretrain.lock);"
            " wait for it to end or stop that process first"
        ]
        written = sorted(p.name for p in (tmp_path / "runs").iterdir() if p.name != ".locks")
        assert len(written) == 1 and written[0].startswith(".pretrain."), written  # the first's, only
    finally:
        first.kill()
        first.wait()
    again = _start(tmp_path, env, "stage.py")  # the kernel dropped the lock with its holder
    try:
        assert again.stdout is not None and again.stdout.readline().strip() == "training"
    finally:
        again.kill()
        again.wait()


def _dvc_project(tmp_path: Path, *stage_args: str, shell: str = "/bin/sh") -> dict[str, str]:
    """A DVC project whose one stage is ``stage.py``; DVC runs its ``cmd`` with ``shell -c``."""
    env = {**_project(tmp_path), "DVC_NO_ANALYTICS": "1", "SHELL": shell}
    subprocess.run(["git", "init", "-q"], cwd=tmp_path, check=True, env=env)
    subprocess.run([sys.executable, "-m", "dvc", "init", "-q"], cwd=tmp_path, check=True, env=env)
    (tmp_path / "dvc.yaml").write_text(
        f"stages:\n  pretrain:\n    cmd: {sys.executable} stage.py {REPO / 'params.yaml'} {' '.join(stage_args)}\n"
        "    outs:\n      - runs/pretrain\n", encoding="utf-8")
    return env


def _stage_of(launcher: int) -> list[int]:
    """The stage's process and any shell between it and ``launcher`` (a shell that does not ``exec``
    its command, as dash, keeps ``stage.py`` in its own command line), nearest to the launcher first."""
    chain = []
    parent = launcher
    while found := [int(p.name) for p in Path("/proc").iterdir() if p.name.isdigit()
                    and parent_of(int(p.name)) == parent and b"stage.py" in (p / "cmdline").read_bytes()]:
        assert len(found) == 1, found
        chain.append(parent := found[0])
    assert chain, f"no stage under {launcher}"
    return chain


def _read_until_training(stream: IO[str]) -> None:
    lines = []
    for line in stream:
        lines.append(line)
        if line.strip() == "training":
            return
    raise AssertionError("the stage never started:\n" + "".join(lines))


def _wait_dead(*pids: int, seconds: float = 30) -> None:
    deadline = time.monotonic() + seconds
    while any(alive(pid) for pid in pids) and time.monotonic() < deadline:
        time.sleep(0.1)


@linux_only
@KERNEL_SIGNAL
def test_sigkill_of_a_flow_stops_its_tethered_dvc_repro_and_the_stage(tmp_path: Path, args: tuple[str, ...]) -> None:
    """A killed flow (many threads; ``dvc repro`` started from one of them) leaves neither ``dvc repro``
    nor its stage running; the tether's parent watch stops them without the kernel's signal."""
    env = _dvc_project(tmp_path, *args)
    flow = _start(tmp_path, env, "flow.py", *args)
    assert flow.stdout is not None and flow.stderr is not None
    dvc = int(flow.stdout.readline())
    _read_until_training(flow.stdout)
    *shells, stage = _stage_of(dvc)
    try:
        flow.kill()
        flow.wait()
        _wait_dead(dvc, *shells, stage)
        assert not alive(dvc), "dvc repro outlived its killed flow"
        assert not alive(stage), "the stage outlived its killed flow"
        assert [p.name for p in (tmp_path / "runs").iterdir()] == [".locks"]
    finally:
        for pid in (dvc, *shells, stage):
            if alive(pid):
                os.kill(pid, signal.SIGKILL)


@linux_only
@KERNEL_SIGNAL
@pytest.mark.parametrize("shell", ["/bin/sh", "/bin/bash"])
def test_sigkill_of_dvc_repro_stops_its_stage(tmp_path: Path, args: tuple[str, ...], shell: str) -> None:
    """Found on CI's machine, where ``$SHELL`` is not bash: DVC runs the stage's ``cmd`` with
    ``$SHELL -c``, and dash (``/bin/sh``) stays between ``dvc repro`` and the stage instead of
    ``exec``-ing it, so the stage's own parent outlived the killed ``dvc repro``."""
    if not Path(shell).exists():
        pytest.skip(f"{shell} is not on this machine")
    env = _dvc_project(tmp_path, *args, shell=shell)
    repro = subprocess.Popen([sys.executable, "-m", "dvc", "repro"], cwd=tmp_path, env=env,
                             stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    assert repro.stdout is not None
    _read_until_training(repro.stdout)
    *shells, stage = _stage_of(repro.pid)
    try:
        repro.kill()
        repro.wait()
        _wait_dead(*shells, stage)
        assert not alive(stage), "the stage outlived its killed dvc repro"
        assert not any(map(alive, shells)), "the shell DVC ran the stage in outlived its killed dvc repro"
        assert [p.name for p in (tmp_path / "runs").iterdir()] == [".locks"]
    finally:
        for pid in (*shells, stage):
            if alive(pid):
                os.kill(pid, signal.SIGKILL)
