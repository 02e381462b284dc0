"""A cap on the instruction set of oneDNN, PyTorch's CPU convolution library: AVX2 unless the user chose.

On a CPU with AVX-512, torch 2.13's oneDNN picks its AVX-512 kernels, and the backward of a 1×1,
stride-2 convolution over fewer than 16 channels in channels-last layout corrupts the heap: the
process dies of a segmentation fault or ``double free or corruption``. Measured on 2026-12-25 on an
AMD EPYC with AVX-512: ``Conv2d(8, 16, 1, stride=2)`` over a (4, 8, 96, 192) channels-last batch,
the width-0.125 network's first downsampling shortcut at 192×384 crops, dies at its first backward;
4 and 12 channels too, 16 and 32 not, 32×64 inputs not. ``ONEDNN_MAX_CPU_ISA=AVX2`` runs it, as
does any AVX2-only CPU (the kinds the committed runs were made on).

So importing ``ucfnet`` sets ``ONEDNN_MAX_CPU_ISA=AVX2`` on x86-64 when the environment does not
name a value: oneDNN reads it when it first runs a primitive, so it holds for every convolution the
process runs afterwards. A user's own value is kept: ``ONEDNN_MAX_CPU_ISA=DEFAULT`` lifts the cap
(oneDNN's AVX-512 kernels, with the crash above at those shapes). GPUs are not affected.
"""

from __future__ import annotations

import os
import platform

#: the environment variable oneDNN reads for its highest instruction set
ISA_VARIABLE = "ONEDNN_MAX_CPU_ISA"
#: the cap ucfnet sets where the user set none
ISA_CAP = "AVX2"


def cap_onednn_isa() -> str | None:
    """Set oneDNN's instruction-set cap to AVX2 on x86-64 unless the environment names one; return
    the variable's value after the call (off x86-64, where oneDNN's instruction sets have other
    names, it is left as it is: None where unset)."""
    if platform.machine().lower() not in ("x86_64", "amd64"):
        return os.environ.get(ISA_VARIABLE)
    return os.environ.setdefault(ISA_VARIABLE, ISA_CAP)
