"""Two CPU processes under torchrun (gloo) train like one process on the same global batch.

The tiny network has no batch norm and no dropout here: batch-norm statistics are per rank and
dropout masks are drawn per rank, so neither can match a single process. What remains differs
only by the order of float additions (DDP averages the two ranks' gradients; one process sums
over the whole batch), hence a tolerance instead of bit equality.
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
from pathlib import Path

import torch

SCRIPT = Path(__file__).with_name("fakes.py")
COMMON = ["--steps-a", "4", "--steps-b", "2", "--items", "6", "--every", "3", "--dropout", "0"]


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def _env() -> dict[str, str]:
    env = dict(os.environ, OMP_NUM_THREADS="1")
    for name in ("WORLD_SIZE", "RANK", "LOCAL_RANK", "MASTER_ADDR", "MASTER_PORT"):
        env.pop(name, None)
    return env


def test_two_processes_match_one_process_on_the_same_global_batch(tmp_path: Path) -> None:
    single = tmp_path / "single.pt"
    subprocess.run([sys.executable, str(SCRIPT), *COMMON, "--batch", "4", "--out", str(single)],
                   check=True, env=_env(), timeout=120)
    double, live = tmp_path / "double.pt", tmp_path / "live"
    subprocess.run(
        [sys.executable, "-m", "torch.distributed.run", "--nnodes", "1", "--nproc_per_node", "2",
         "--master_addr", "127.0.0.1", "--master_port", str(_free_port()),
         str(SCRIPT), *COMMON, "--batch", "2", "--out", str(double), "--checkpoint", str(tmp_path / "ck.pt"),
         "--live", str(live)],
        check=True, env=_env(), timeout=180,
    )
    one, two = torch.load(single), torch.load(double)
    assert one["step"] == two["step"] == 6
    for name, value in one["state"].items():
        torch.testing.assert_close(two["state"][name], value, rtol=1e-5, atol=1e-6)
    # the logged loss is the mean over ranks: the single-process loss of the whole batch
    torch.testing.assert_close(torch.tensor(two["losses"]), torch.tensor(one["losses"]), rtol=1e-5, atol=1e-6)
    # only rank 0 logs: one row per step, not two
    rows = (live / "plots" / "metrics" / "loss.tsv").read_text().strip().splitlines()
    assert len(rows) == 1 + 6
    assert (tmp_path / "ck.pt").is_file()
