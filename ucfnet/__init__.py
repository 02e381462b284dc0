"""UCFNet: uncertainty-based cascade and fused cost volumes, and uncertainty-based pseudo-labels."""

from ucfnet.onednn import cap_onednn_isa

__version__ = "0.1.0"

cap_onednn_isa()  # before any convolution runs: oneDNN's AVX-512 kernels crash at some shapes (ucfnet/onednn.py)
