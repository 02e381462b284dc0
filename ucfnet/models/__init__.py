"""Networks: the UCFNet stereo network, the area-level uncertainty network, the monocular depth network.

``from ucfnet.models import UCFNet`` keeps working, but nothing is imported until a name is asked
for, so importing one network never loads the others.
"""

from __future__ import annotations

import importlib
from typing import Any

#: public name → the module that defines it (read by the DVC deps test, so keep it a literal)
_LAZY_EXPORTS = {
    "UCFNet": "ucfnet.models.stereo.network",
    "StereoNetworkError": "ucfnet.models.stereo.network",
    "AreaUncertaintyNet": "ucfnet.models.area.network",
    "MonoDepthNet": "ucfnet.models.mono",
    "ResNet34Encoder": "ucfnet.models.resnet",
}

__all__ = sorted(_LAZY_EXPORTS)


def __getattr__(name: str) -> Any:
    module = _LAZY_EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'ucfnet.models' has no attribute {name!r}")
    return getattr(importlib.import_module(module), name)
