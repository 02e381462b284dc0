"""Single-file checkpoints: model configs beside state dicts, loadable with ``weights_only=True``.

Layout of the saved dict (only tensors, containers and Python primitives, never pickled objects)::

    {
      "format": "ucfnet-checkpoint", "version": 1,
      "stereo": {"config": {...UCFNet kwargs...}, "state": state_dict},
      "area":   {"config": {...AreaUncertaintyNet kwargs...}, "state": state_dict} | None,
      "mono":   {"config": {...}, "state": state_dict} | None,
      "meta":   {...JSON-like: stage, round, step, params hash...},
      "training": {...resume state: optimizer state dicts, step, RNG tensors...} | None,
      "payload_sha256": hex digest of everything above (every key path with its value: configs,
                        metadata and each tensor's dtype, shape and bytes), in key order,
    }

The digest catches same-size corruption that a file's size and mtime (and so ``dvc status``)
cannot see: a flipped byte in a tensor, and one in a config (``max_disp``) or the metadata. Files of
before it still load: one with the older ``sha256`` (its tensors only) is checked against that,
one with neither unchecked.
"""

from __future__ import annotations

import hashlib
import os
import shutil
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from torch import nn

from ucfnet.errors import CheckpointError
from ucfnet.io.atomic import atomic_path

FORMAT = "ucfnet-checkpoint"
VERSION = 1
#: the payload key of the whole payload's digest (what :func:`save_checkpoint` writes)
CHECKSUM_KEY = "payload_sha256"
#: the key of the tensors-only digest of older checkpoints (checked where it is the only one)
TENSOR_CHECKSUM_KEY = "sha256"
_CHECKSUM_KEYS = (CHECKSUM_KEY, TENSOR_CHECKSUM_KEY)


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


def _leaves(value: Any, key: str = "", legacy: str = "") -> Iterator[tuple[str, str, Any]]:
    """Every tensor and primitive inside ``value`` with its key path (typed, so ``{"1": x}`` and
    ``[x]`` hash apart) and the bare path the older tensors-only digest used, dict keys in sorted
    order; an empty container is a leaf of its own, so ``{}`` and ``None`` hash apart."""
    if isinstance(value, dict) and value:
        for name in sorted(value, key=str):
            yield from _leaves(value[name], f"{key}/{type(name).__name__}:{name}", f"{legacy}/{name}")
    elif isinstance(value, (list, tuple)) and value:
        for index, item in enumerate(value):
            yield from _leaves(item, f"{key}/{type(value).__name__}[{index}]", f"{legacy}/{index}")
    else:
        yield key, legacy, value


def _update(digest: Any, key: str, value: Any, *, tensors_only: bool) -> None:
    if isinstance(value, torch.Tensor):
        flat = value.detach().cpu().contiguous().reshape(-1)
        digest.update(f"{key}|{flat.dtype}|{tuple(value.shape)}|".encode())
        digest.update(flat.view(torch.uint8).numpy().tobytes() if flat.numel() else b"")
    elif not tensors_only:
        digest.update(f"{key}|{type(value).__name__}|{value!r}|".encode())


def payload_checksum(payload: dict[str, Any]) -> str:
    """SHA-256 over every key path and value in ``payload`` (configs, metadata, training state and
    each tensor's dtype, shape and bytes; its checksum keys aside)."""
    digest = hashlib.sha256()
    for key, _, value in _leaves({k: v for k, v in payload.items() if k not in _CHECKSUM_KEYS}):
        _update(digest, key, value, tensors_only=False)
    return digest.hexdigest()


def tensor_checksum(payload: dict[str, Any]) -> str:
    """The older digest (:data:`TENSOR_CHECKSUM_KEY`): SHA-256 over the key path, dtype, shape and
    bytes of every tensor in ``payload`` alone."""
    digest = hashlib.sha256()
    for _, legacy, value in _leaves({k: v for k, v in payload.items() if k not in _CHECKSUM_KEYS}):
        _update(digest, legacy, value, tensors_only=True)
    return digest.hexdigest()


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
    payload[CHECKSUM_KEY] = payload_checksum(payload)
    path = Path(path)
    # Through a file handle: given a path, torch.save names the archive's records after the
    # (random) temporary file, and the same weights would hash differently on every run.
    try:
        with atomic_path(path) as tmp, open(tmp, "wb") as handle:
            torch.save(payload, handle)
    except (OSError, RuntimeError) as exc:  # a full disk reaches torch's writer as "unexpected pos"
        raise CheckpointError(f"checkpoint {path} could not be written ({_write_failure(exc, path)});"
                              " any earlier file there is unchanged") from exc
    return path


def _write_failure(exc: Exception, path: Path) -> str:
    if isinstance(exc, OSError) and exc.strerror:
        return exc.strerror
    try:
        free = shutil.disk_usage(path.parent).free
    except OSError:
        return str(exc).strip().splitlines()[-1][:200] if str(exc).strip() else type(exc).__name__
    return f"{free / 2**20:.1f} MiB free on its disk; torch: {str(exc).strip().splitlines()[-1][:120]}"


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
    except (TypeError, KeyError, ValueError) as exc:
        raise CheckpointError(f"checkpoint {path}: the {role} network's config is invalid ({exc})") from exc
    problem = state_mismatch(model.state_dict(), entry.get("state") or {})
    if problem:
        raise CheckpointError(f"checkpoint {path}: the {role} network's weights do not fit its config"
                              f" {_short_config(entry['config'])}: {problem}")
    model.load_state_dict(entry["state"])
    return model


def _short_config(config: dict[str, Any]) -> str:
    return "(" + ", ".join(f"{key}={value!r}" for key, value in sorted(config.items())) + ")"


def state_mismatch(expected: dict[str, torch.Tensor], saved: dict[str, Any]) -> str | None:
    """One short line on how ``saved`` differs from a network's ``expected`` state dict, or None."""
    missing = sorted(set(expected) - set(saved))
    unexpected = sorted(set(saved) - set(expected))
    shapes = [key for key in sorted(set(expected) & set(saved))
              if not isinstance(saved[key], torch.Tensor) or saved[key].shape != expected[key].shape]
    parts = []
    if shapes:
        first = shapes[0]
        saved_shape = tuple(getattr(saved[first], "shape", ()))
        parts.append(f"{len(shapes)} of {len(expected)} tensors have another shape (first {first}:"
                     f" saved {saved_shape}, expected {tuple(expected[first].shape)})")
    if missing:
        parts.append(f"{len(missing)} missing (first {missing[0]})")
    if unexpected:
        parts.append(f"{len(unexpected)} unexpected (first {unexpected[0]})")
    return "; ".join(parts) or None


def read_checkpoint_payload(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Load the raw checkpoint dict safely (``weights_only=True``), validating its format."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint {path} does not exist")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:
        raise CheckpointError(f"checkpoint {path} is not a ucfnet checkpoint: {load_failure(exc)}") from exc
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise CheckpointError(f"checkpoint {path} is not a ucfnet checkpoint (no '{FORMAT}' header)")
    if payload.get("version") != VERSION:
        raise CheckpointError(
            f"checkpoint {path} has format version {payload.get('version')}, expected {VERSION}"
        )
    check_payload(payload, path)
    return payload


def check_payload(payload: dict[str, Any], path: Path) -> None:
    """Refuse a payload whose contents differ from the digest it was saved with, in one line."""
    if payload.get(CHECKSUM_KEY) is not None:
        intact, what = payload[CHECKSUM_KEY] == payload_checksum(payload), "its contents (config, metadata, tensors)"
    elif payload.get(TENSOR_CHECKSUM_KEY) is not None:
        intact, what = payload[TENSOR_CHECKSUM_KEY] == tensor_checksum(payload), "its tensors"
    else:
        return
    if not intact:
        raise CheckpointError(f"checkpoint {path} is corrupt: {what} do not match the SHA-256 it was saved"
                              " with (restore it, e.g. with `dvc checkout`, or re-create it)")


def load_failure(exc: BaseException) -> str:
    """Why torch.load refused a file, on one line and without its advice to unpickle it
    (``weights_only=False`` would run whatever code the file holds): the object it names, if any."""
    lines = [line.strip() for line in str(exc).splitlines() if line.strip()]
    text = " ".join(lines)
    if "weights_only" in text or "Unsupported global" in text or "Weights only load failed" in text:
        named = next((line for line in lines if "GLOBAL" in line), None)
        return ("it holds Python objects that a safe (weights-only) load never unpickles"
                + (f" ({named[:160]})" if named else "") + "; a damaged file reads so too")
    first = lines[0] if lines else ""
    return (f"{type(exc).__name__}: {first}" if len(first) < 40 else first)[:200]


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


