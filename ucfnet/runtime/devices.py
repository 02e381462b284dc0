"""Device selection: ``auto`` (CUDA when available, else CPU), ``cpu`` or ``cuda:N``."""

from __future__ import annotations

import torch

from ucfnet.errors import ConfigError


def resolve_device(spec: str = "auto") -> torch.device:
    """Turn a device spec from params or the CLI into a ``torch.device``."""
    if spec == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if spec == "cpu":
        return torch.device("cpu")
    if spec.startswith("cuda"):
        if not torch.cuda.is_available():
            raise ConfigError(f"device {spec!r} was requested but CUDA is not available; use 'auto' or 'cpu'")
        device = torch.device(spec)
        if device.index is not None and device.index >= torch.cuda.device_count():
            raise ConfigError(
                f"device {spec!r}: only {torch.cuda.device_count()} CUDA device(s) are visible"
            )
        return device
    raise ConfigError(f"device {spec!r} is not one of 'auto', 'cpu', 'cuda' or 'cuda:N'")
