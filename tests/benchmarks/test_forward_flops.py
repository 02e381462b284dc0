"""benchmarks/forward.py's FLOP count and peak: the oneDNN convolutions count like aten's, and the
peak per cycle follows the CPU's vector units."""

from __future__ import annotations

import sys
from pathlib import Path

import torch
import torch.nn.functional as F
from torch.utils.flop_counter import FlopCounterMode

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))

from forward import flop_per_cycle

from ucfnet.models.ops.conv3d import Conv3d


def _flops(fn) -> int:
    with torch.inference_mode(), FlopCounterMode(display=False) as counter:
        fn()
    return counter.get_total_flops()


def test_a_onednn_convolution_counts_the_flops_of_the_stock_one() -> None:
    conv = Conv3d(8, 12, 3, stride=(1, 2, 2), padding=1).eval()
    x = torch.rand(1, 8, 6, 10, 14)
    fast = _flops(lambda: conv(x))
    stock = _flops(lambda: F.conv3d(x, conv.weight, conv.bias, conv.stride, conv.padding))
    out = F.conv3d(x, conv.weight, None, conv.stride, conv.padding)
    assert fast == stock == 2 * out.numel() * 8 * 27


def test_peak_flop_per_cycle_follows_the_vector_units() -> None:
    assert flop_per_cycle({"avx512f", "amx_bf16", "avx512_bf16"}, "GenuineIntel", 6, 143) == {"fp32": 64, "bf16": 1024}
    assert flop_per_cycle({"avx512f", "avx512_bf16"}, "AuthenticAMD", 25, 17) == {"fp32": 64, "bf16": 128}
    assert flop_per_cycle({"avx2", "fma"}, "AuthenticAMD", 23, 49) == {"fp32": 32, "bf16": 32}
    assert flop_per_cycle({"avx2", "fma"}, "AuthenticAMD", 23, 1) == {"fp32": 16, "bf16": 16}
