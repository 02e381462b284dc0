"""UCFNet: uncertainty-based cascade and fused cost volumes, and uncertainty-based pseudo-labels."""

__version__ = "0.1.0"
