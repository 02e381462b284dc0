"""UCFNet: uncertainty-based cascade and fused cost volumes, and uncertainty-based pseudo-labels."""

from ucfnet.cpu_isa import cap_cpu_isa

__version__ = "0.1.0"

cap_cpu_isa()  # before any kernel runs: AVX2 on an AVX-512 CPU (a oneDNN crash, the committed files' bits)
