"""On a CPU with AVX-512, importing ucfnet caps PyTorch's CPU kernels at AVX2, as on the CPUs the
committed runs were made on, unless the user chose otherwise.

Two reasons, both measured on 2026-12-25 on an AMD EPYC with AVX-512 (torch 2.13.0, CPU build):

* **A crash.** oneDNN (PyTorch's CPU convolutions) picks its AVX-512 kernels there, and the
  backward of a 1×1, stride-2 convolution over fewer than 16 channels in channels-last layout
  corrupts the heap: the process dies of a segmentation fault or ``double free or corruption``.
  ``Conv2d(8, 16, 1, stride=2)`` over a (4, 8, 96, 192) channels-last batch, the width-0.125
  network's first downsampling shortcut at 192×384 crops, dies at its first backward; 4 and 12
  channels too, 16 and 32 not, 32×64 inputs not. ``ONEDNN_MAX_CPU_ISA=AVX2`` runs it.
* **The committed files.** With both libraries at AVX2 (oneDNN by ``ONEDNN_MAX_CPU_ISA``, PyTorch's
  own kernels by ``ATEN_CPU_CAPABILITY``), ``ucfnet evaluate`` of the release on the motorcycle at
  two threads gives ``weights/metrics/middlebury-motorcycle.json``'s EPE to the last bit; with
  either at AVX-512 it does not (1.35198208…32 or …11 against …62 px).

Both libraries read their variable when they first run a kernel, so the cap holds for everything
the process runs after ``import ucfnet`` (a kernel run before it has fixed the choice already). A
variable the user has set is kept; ``UCFNET_CAP_CPU_ISA=0`` leaves both alone (AVX-512 kernels: faster
convolutions where they do not crash, other float sums). CPUs without AVX-512, other
architectures and GPUs are untouched.
"""

from __future__ import annotations

import os
from pathlib import Path

#: each library's variable for its highest instruction set, and the cap ucfnet gives it
CAPS = {"ONEDNN_MAX_CPU_ISA": "AVX2", "ATEN_CPU_CAPABILITY": "avx2"}
#: set to 0 to leave the libraries' own choice
OPT_OUT = "UCFNET_CAP_CPU_ISA"
CPUINFO = Path("/proc/cpuinfo")


def has_avx512(cpuinfo: Path = CPUINFO) -> bool:
    """Whether the first CPU's flags in ``cpuinfo`` (Linux's format) include AVX-512 (``avx512f``);
    False where there is no such file."""
    try:
        with cpuinfo.open(encoding="utf-8", errors="replace") as lines:
            flags = next((line for line in lines if line.startswith("flags")), "")
    except OSError:
        return False
    return "avx512f" in flags.split()


def cap_cpu_isa(cpuinfo: Path = CPUINFO) -> dict[str, str]:
    """On a CPU with AVX-512, set each of :data:`CAPS` the environment does not set yet, unless
    ``UCFNET_CAP_CPU_ISA=0``; return the variables this call set."""
    if os.environ.get(OPT_OUT, "1") == "0" or not has_avx512(cpuinfo):
        return {}
    return {name: os.environ.setdefault(name, cap) for name, cap in CAPS.items() if name not in os.environ}
