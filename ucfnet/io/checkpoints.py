"""Single-file checkpoints: model configs beside state dicts, loadable with ``weights_only=True``.

Layout of the saved dict (only tensors, containers and Python primitives, never pickled objects)::

    {
      "format": "ucfnet-checkpoint", "version": 1,
      "stereo": {"config": {...UCFNet kwargs...}, "state": state_dict},
      "area":   {"config": {...AreaUncertaintyNet kwargs...}, "state": state_dict} | None,
      "mono":   {"config": {...}, "state": state_dict} | None,
      "meta":   {...JSON-like: stage, round, step, params hash...},
      "training": {...resume state: optimizer state dicts, step, RNG tensors...} | None,
    }
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from torch import nn

from ucfnet.errors import CheckpointError
from ucfnet.io.atomic import atomic_path

FORMAT = "ucfnet-checkpoint"
VERSION = 1


@dataclass
class Checkpoint:
    """What a checkpoint file holds, with the networks rebuilt from their configs."""

    stereo: nn.Module | None
    area: nn.Module | None = None
    mono: nn.Module | None = None
    meta: dict[str, Any] = field(default_factory=dict)
    training: dict[str, Any] | None = None
    path: Path | None = None


def _entry(model: nn.Module | None) -> dict[str, Any] | None:
    if model is None:
        return None
    config = getattr(model, "config", None)
    if not isinstance(config, dict):
        raise TypeError(f"{type(model).__name__} has no `config` dict; it cannot be checkpointed")
    state = {k: v.detach().cpu() for k, v in model.state_dict().items()}
    return {"class": type(model).__name__, "config": dict(config), "state": state}


def save_checkpoint(
    path: str | os.PathLike[str],
    *,
    stereo: nn.Module | None,
    area: nn.Module | None = None,
    mono: nn.Module | None = None,
    meta: dict[str, Any] | None = None,
    training: dict[str, Any] | None = None,
) -> Path:
    """Write a checkpoint atomically (temporary file, then rename) and return its path."""
    payload = {
        "format": FORMAT,
        "version": VERSION,
        "stereo": _entry(stereo),
        "area": _entry(area),
        "mono": _entry(mono),
        "meta": dict(meta or {}),
        "training": training,
    }
    path = Path(path)
    # Through a file handle: given a path, torch.save names the archive's records after the
    # (random) temporary file, and the same weights would hash differently on every run.
    with atomic_path(path) as tmp, open(tmp, "wb") as handle:
        torch.save(payload, handle)
    return path


def _model_classes() -> dict[str, type[nn.Module]]:
    # Imported here: io/ sits below models/, and only loading a checkpoint needs the networks.
    from ucfnet.models.area.network import AreaUncertaintyNet
    from ucfnet.models.mono import MonoDepthNet
    from ucfnet.models.stereo.network import UCFNet

    return {cls.__name__: cls for cls in (UCFNet, AreaUncertaintyNet, MonoDepthNet)}


def _build(entry: dict[str, Any] | None, path: Path, role: str) -> nn.Module | None:
    if entry is None:
        return None
    classes = _model_classes()
    cls = classes.get(entry.get("class", ""))
    if cls is None:
        raise CheckpointError(f"checkpoint {path}: {role} network class {entry.get('class')!r} is unknown")
    try:
        model = cls(**entry["config"])
        model.load_state_dict(entry["state"])
    except (TypeError, KeyError, RuntimeError) as exc:
        raise CheckpointError(f"checkpoint {path}: the {role} network does not match its config ({exc})") from exc
    return model


def read_checkpoint_payload(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Load the raw checkpoint dict safely (``weights_only=True``), validating its format."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint {path} does not exist")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:
        raise CheckpointError(f"checkpoint {path} is not a readable ucfnet checkpoint ({exc})") from exc
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise CheckpointError(f"checkpoint {path} is not a ucfnet checkpoint (no '{FORMAT}' header)")
    if payload.get("version") != VERSION:
        raise CheckpointError(
            f"checkpoint {path} has format version {payload.get('version')}, expected {VERSION}"
        )
    return payload


def load_checkpoint(path: str | os.PathLike[str], device: torch.device | str = "cpu") -> Checkpoint:
    """Load a checkpoint and rebuild its networks on ``device`` (in eval mode)."""
    path = Path(path)
    payload = read_checkpoint_payload(path)
    nets = {role: _build(payload.get(role), path, role) for role in ("stereo", "area", "mono")}
    for net in nets.values():
        if net is not None:
            net.to(device).eval()
    return Checkpoint(
        stereo=nets["stereo"], area=nets["area"], mono=nets["mono"],
        meta=dict(payload.get("meta") or {}), training=payload.get("training"), path=path,
    )


