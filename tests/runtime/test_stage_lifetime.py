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

import pytest

REPO = Path(__file__).resolve().parents[2]

STAGE = textwrap.dedent(
    """
    import sys, time
    from pathlib import Path
    from ucfnet.io.atomic import atomic_directory
    from ucfnet.runtime.stage import run_stage, start_stage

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
    child = subprocess.Popen([sys.executable, "stage.py", sys.argv[1]])
    print(child.pid, flush=True)
    child.wait()
    """
)

linux_only = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux's")


def _alive(pid: int) -> bool:
    stat = Path(f"/proc/{pid}/stat")
    try:
        return stat.read_text().split()[2] != "Z"
    except (FileNotFoundError, ProcessLookupError):
        return False


def _project(tmp_path: Path) -> dict[str, str]:
    (tmp_path / "stage.py").write_text(STAGE, encoding="utf-8")
    (tmp_path / "parent.py").write_text(PARENT, encoding="utf-8")
    return {**os.environ, "PYTHONPATH": str(REPO), "OMP_NUM_THREADS": "1"}


def _start(tmp_path: Path, env: dict[str, str], script: str) -> subprocess.Popen[str]:
    return subprocess.Popen([sys.executable, script, str(REPO / "params.yaml")], cwd=tmp_path, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


@linux_only
def test_sigkill_of_the_parent_stops_the_stage_and_unwinds_it(tmp_path: Path) -> None:
    parent = _start(tmp_path, _project(tmp_path), "parent.py")
    assert parent.stdout is not None
    stage = int(parent.stdout.readline())
    try:
        assert parent.stdout.readline().strip() == "training"
        os.kill(parent.pid, signal.SIGKILL)
        parent.wait()
        deadline = time.monotonic() + 30
        while _alive(stage) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not _alive(stage), "the stage outlived its killed parent"
        runs = tmp_path / "runs"
        assert sorted(p.name for p in runs.iterdir()) == [".locks"]  # SIGTERM unwound: no .pretrain.* left
    finally:
        if _alive(stage):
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


@linux_only
def test_sigkill_of_dvc_repro_stops_its_stage(tmp_path: Path) -> None:
    env = {**_project(tmp_path), "DVC_NO_ANALYTICS": "1"}
    subprocess.run(["git", "init", "-q"], cwd=tmp_path, check=True, env=env)
    subprocess.run([sys.executable, "-m", "dvc", "init", "-q"], cwd=tmp_path, check=True, env=env)
    (tmp_path / "dvc.yaml").write_text(
        f"stages:\n  pretrain:\n    cmd: {sys.executable} stage.py {REPO / 'params.yaml'}\n"
        "    outs:\n      - runs/pretrain\n", encoding="utf-8")
    repro = subprocess.Popen([sys.executable, "-m", "dvc", "repro"], cwd=tmp_path, env=env,
                             stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    assert repro.stdout is not None
    lines = []
    for line in repro.stdout:
        lines.append(line)
        if line.strip() == "training":
            break
    stage = [p for p in Path("/proc").iterdir() if p.name.isdigit() and _parent(p) == repro.pid
             and b"stage.py" in (p / "cmdline").read_bytes()]
    assert len(stage) == 1, "".join(lines)
    try:
        repro.kill()
        repro.wait()
        deadline = time.monotonic() + 30
        while _alive(int(stage[0].name)) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not _alive(int(stage[0].name)), "the stage outlived its killed dvc repro"
        assert [p.name for p in (tmp_path / "runs").iterdir()] == [".locks"]
    finally:
        if _alive(int(stage[0].name)):
            os.kill(int(stage[0].name), signal.SIGKILL)


def _parent(proc: Path) -> int:
    try:
        return int((proc / "stat").read_text().rsplit(")", 1)[1].split()[1])
    except (OSError, IndexError, ValueError):
        return -1
