"""On an AVX-512 CPU, importing ucfnet caps oneDNN and PyTorch's kernels at AVX2 unless the user chose,
and the convolution that oneDNN's AVX-512 kernels crash on then trains (on other CPUs it trains either
way)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from ucfnet.cpu_isa import CAPS, OPT_OUT, cap_cpu_isa, has_avx512

AVX512 = "processor\t: 0\nflags\t\t: fpu sse2 avx2 fma avx512f avx512bw\n"
AVX2 = "processor\t: 0\nflags\t\t: fpu sse2 avx2 fma\n"


@pytest.fixture
def cpuinfo(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    for name in (*CAPS, OPT_OUT):
        monkeypatch.delenv(name, raising=False)
    return tmp_path / "cpuinfo"


def test_an_avx512_cpu_gets_both_caps_and_a_users_own_value_is_kept(cpuinfo: Path,
                                                                    monkeypatch: pytest.MonkeyPatch) -> None:
    cpuinfo.write_text(AVX512)
    monkeypatch.setenv("ATEN_CPU_CAPABILITY", "avx512")
    assert cap_cpu_isa(cpuinfo) == {"ONEDNN_MAX_CPU_ISA": "AVX2"}
    assert os.environ["ONEDNN_MAX_CPU_ISA"] == "AVX2" and os.environ["ATEN_CPU_CAPABILITY"] == "avx512"


def test_other_cpus_and_the_opt_out_are_left_alone(cpuinfo: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    assert not has_avx512(cpuinfo) and cap_cpu_isa(cpuinfo) == {}  # no /proc/cpuinfo: not Linux
    cpuinfo.write_text(AVX2)
    assert cap_cpu_isa(cpuinfo) == {}
    cpuinfo.write_text(AVX512)
    monkeypatch.setenv(OPT_OUT, "0")
    assert cap_cpu_isa(cpuinfo) == {}
    assert not any(name in os.environ for name in CAPS)


def test_importing_ucfnet_sets_the_caps_of_this_cpu() -> None:
    environ = {key: value for key, value in os.environ.items() if key not in (*CAPS, OPT_OUT)}
    code = "import os, ucfnet; print(' '.join(os.environ.get(name, '-') for name in ucfnet.cpu_isa.CAPS))"
    shown = subprocess.run([sys.executable, "-c", code], env=environ, capture_output=True, text=True,
                           check=True).stdout.split()
    assert shown == (list(CAPS.values()) if has_avx512() else ["-", "-"])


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
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0 and done.stdout.strip() == "True", done.stderr[-500:]
