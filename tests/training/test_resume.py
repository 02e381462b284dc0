"""A training process SIGKILLed after a checkpoint and restarted ends with the same weights, bit for bit."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import torch

from ucfnet.io.checkpoints import read_checkpoint_payload

SCRIPT = Path(__file__).with_name("fakes.py")
# 5 items, batch 2: checkpoints at steps 3, 6, 9 fall mid-epoch; dropout and an LR milestone on.
ARGS = ["--steps-a", "8", "--steps-b", "4", "--batch", "2", "--items", "5", "--every", "3"]


def _env() -> dict[str, str]:
    env = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
    for name in ("WORLD_SIZE", "RANK", "LOCAL_RANK"):
        env.pop(name, None)
    return env


def _run(*args: str) -> None:
    subprocess.run([sys.executable, str(SCRIPT), *ARGS, *args], check=True, env=_env(), timeout=120)


def _checkpoint_step(path: Path) -> int:
    try:
        return int(read_checkpoint_payload(path)["training"]["global_step"])
    except Exception:  # not written yet (or being replaced): keep polling
        return 0


def test_sigkill_then_restart_matches_uninterrupted_run(tmp_path: Path) -> None:
    _run("--out", str(tmp_path / "reference.pt"))

    ckpt, live = tmp_path / "resume.pt", tmp_path / "live"
    out = tmp_path / "resumed.pt"
    # slow items (0.1 s each) leave time to kill the run between checkpoints
    victim = subprocess.Popen([sys.executable, str(SCRIPT), *ARGS, "--sleep", "0.1", "--checkpoint", str(ckpt),
                               "--live", str(live), "--out", str(out)], env=_env())
    deadline = time.monotonic() + 90
    try:
        while _checkpoint_step(ckpt) < 3:
            assert victim.poll() is None, "the training process ended before its first checkpoint"
            assert time.monotonic() < deadline, "no checkpoint within 90 s"
            time.sleep(0.05)
    finally:
        victim.send_signal(signal.SIGKILL)
        victim.wait()
    killed_at = _checkpoint_step(ckpt)
    assert victim.returncode == -signal.SIGKILL
    assert 3 <= killed_at < 12 and not out.exists()

    _run("--checkpoint", str(ckpt), "--live", str(live), "--out", str(out))
    reference, resumed = torch.load(tmp_path / "reference.pt"), torch.load(out)
    assert resumed["resumed_from"] == killed_at and resumed["step"] == reference["step"] == 12
    assert reference["state"].keys() == resumed["state"].keys()
    for name, value in reference["state"].items():
        assert torch.equal(value, resumed["state"][name]), name
    assert resumed["losses"] == reference["losses"][killed_at:]
