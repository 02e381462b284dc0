"""Importing ucfnet caps oneDNN at AVX2 unless the user chose, and the convolution that AVX-512 kernels
crash on then trains (on an AVX2-only CPU the second test passes either way)."""

from __future__ import annotations

import os
import platform
import subprocess
import sys

import pytest

from ucfnet.onednn import ISA_CAP, ISA_VARIABLE

X86 = platform.machine().lower() in ("x86_64", "amd64")


def _run(code: str, **env: str) -> subprocess.CompletedProcess[str]:
    environ = {key: value for key, value in os.environ.items() if key != ISA_VARIABLE} | env
    return subprocess.run([sys.executable, "-c", code], env=environ, capture_output=True, text=True, timeout=300)


@pytest.mark.skipif(not X86, reason="the cap names an x86 instruction set")
def test_import_sets_the_cap_and_keeps_a_users_own_value() -> None:
    code = f"import os, ucfnet; print(os.environ[{ISA_VARIABLE!r}])"
    assert _run(code).stdout.strip() == ISA_CAP
    assert _run(code, **{ISA_VARIABLE: "DEFAULT"}).stdout.strip() == "DEFAULT"


def test_the_shortcut_that_avx512_kernels_crash_on_trains_after_import() -> None:
    code = """
import ucfnet
import torch
torch.set_num_threads(1)
conv = torch.nn.Conv2d(8, 16, 1, stride=2, bias=False).to(memory_format=torch.channels_last)
x = torch.randn(4, 8, 96, 192).to(memory_format=torch.channels_last).requires_grad_()
for _ in range(3):
    conv(x).square().mean().backward()
print(conv.weight.grad.abs().sum().item() > 0)
"""
    done = _run(code)
    assert done.returncode == 0 and done.stdout.strip() == "True", done.stderr[-500:]
