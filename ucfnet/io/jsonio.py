"""Small, strict, DVC-diffable JSON: NaN/inf become null, NumPy scalars plain numbers."""

from __future__ import annotations

import json
import math
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from ucfnet.io.atomic import atomic_write_text


def json_safe(value: Any) -> Any:
    """``value`` with NaN/inf replaced by None and NumPy scalars by Python numbers, recursively."""
    if isinstance(value, Mapping):
        return {str(key): json_safe(item) for key, item in value.items()}
    if isinstance(value, list | tuple):
        return [json_safe(item) for item in value]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def write_json(path: str | os.PathLike[str], payload: Any) -> Path:
    """Write ``payload`` as indented, key-sorted strict JSON, atomically."""
    atomic_write_text(path, json.dumps(json_safe(payload), indent=2, sort_keys=True) + "\n")
    return Path(path)
