"""benchmarks/gpu_check.py runs on CPU (``--device cpu``), so the script cannot rot before a GPU is lent."""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))

from gpu_check import main


def test_the_gpu_check_runs_on_cpu_and_prints_one_row_per_build_and_precision(capsys) -> None:
    code = main(["--device", "cpu", "--height", "32", "--width", "64", "--max-disp", "32", "--net-width", "0.125",
                 "--runs", "1", "--precisions", "fp32", "bf16"])
    out = capsys.readouterr().out
    assert code == 0 and "gpu_check: passed" in out
    rows = [line.split() for line in out.splitlines() if line.startswith(("reference", "fast"))]
    assert [(r[0], r[1]) for r in rows] == [("reference", "fp32"), ("fast", "fp32"), ("reference", "bf16"),
                                            ("fast", "bf16")]
    assert all(r[-1] == "yes" for r in rows)
