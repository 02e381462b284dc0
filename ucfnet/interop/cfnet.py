"""Start from CFNet's weights: convert a published CFNet checkpoint into a ucfnet checkpoint.

CFNet (Shen et al., CVPR 2021) is the conference version of UCFNet; at ``width=1.0`` every layer
its forward pass uses has a counterpart here with the same shape (``docs/network.md``, "Starting
from CFNet's weights", lists the differences and how each is handled). The rules that pair the
tensors are in :mod:`ucfnet.interop.cfnet_layout`; this module reads the file safely
(``torch.load(weights_only=True)``), checks every tensor, applies the two transforms the
networks' conventions need (negated output convolutions, reordered volume channels) and writes a
ucfnet checkpoint with a report of what has no counterpart in either direction.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

from ucfnet.errors import CheckpointError, InputFileError, InvalidInputError
from ucfnet.interop import cfnet_layout as layout
from ucfnet.io.checkpoints import FORMAT as UCFNET_FORMAT
from ucfnet.io.checkpoints import load_failure, save_checkpoint
from ucfnet.io.checksums import file_checksum
from ucfnet.models.stereo.layers import ACTIVATIONS
from ucfnet.models.stereo.network import UCFNet

PARALLEL_PREFIX = "module."  # CFNet saves its nn.DataParallel wrapper's state dict
INIT_SEED = 0  # the tensors CFNet has no counterpart for start from a fixed initialisation
DEFAULT_MAX_DISP = 256  # CFNet's SceneFlow test setting

Transform = Callable[[torch.Tensor], torch.Tensor]


class CFNetCheckpointError(CheckpointError):
    """The file given as a CFNet checkpoint is unreadable or not CFNet's (names the file and the tensor)."""


@dataclass(frozen=True)
class Unmapped:
    """A tensor with no counterpart in the other network, and why."""

    name: str
    reason: str


@dataclass
class CFNetImport:
    """The converted network and what the conversion did.

    ``state`` is the network's state dict (its tensors, not copies); ``mapped`` is ucfnet name →
    CFNet name (without ``module.``) for every transferred tensor;
    ``transformed`` says what was done to the few that are not plain copies; ``unused`` are the
    CFNet tensors with no ucfnet counterpart, ``left_at_init`` the ucfnet tensors CFNet cannot fill.
    """

    network: UCFNet
    state: dict[str, torch.Tensor]
    source: str
    activation: str
    mapped: dict[str, str]
    transformed: dict[str, str]
    unused: list[Unmapped]
    left_at_init: list[Unmapped]
    scalars: dict[str, float]
    sha256: str | None = None
    extra: dict[str, Any] = field(default_factory=dict)

    def meta(self) -> dict[str, Any]:
        """What the checkpoint records about its origin (JSON-like, loads with ``weights_only=True``)."""
        return {
            "source": "cfnet",
            "source_file": self.source,
            "source_sha256": self.sha256,
            "activation": self.activation,
            "mapped_tensors": len(self.mapped),
            "transformed": dict(self.transformed),
            "learned_scalars": dict(self.scalars),
            "cfnet_unused": [{"name": u.name, "reason": u.reason} for u in self.unused],
            "ucfnet_left_at_init": [{"name": u.name, "reason": u.reason} for u in self.left_at_init],
            **self.extra,
        }


def _shape(tensor: torch.Tensor) -> str:
    return "x".join(map(str, tensor.shape)) or "scalar"


def read_cfnet_checkpoint(path: str | os.PathLike[str]) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    """CFNet's state dict from a checkpoint file, names without ``module.``, and the file's other
    plain entries (``epoch``); read with ``torch.load(weights_only=True)``, so a file holding
    arbitrary Python objects is refused rather than executed.

    Raises:
        CFNetCheckpointError: the file is missing, unreadable, or not a dict with a ``"model"``
            state dict of tensors.
    """
    path = Path(path)
    if not path.is_file():
        raise CFNetCheckpointError(f"{path}: no such file (expected a CFNet checkpoint)")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as error:
        raise CFNetCheckpointError(
            f"{path}: not a CFNet checkpoint: it could not be read by torch.load(weights_only=True)"
            f" ({load_failure(error)})"
        ) from error
    if isinstance(payload, Mapping) and payload.get("format") == UCFNET_FORMAT:
        raise CFNetCheckpointError(f"{path}: this is a ucfnet checkpoint already, not a CFNet one")
    if not isinstance(payload, Mapping) or "model" not in payload:
        found = sorted(map(str, payload)) if isinstance(payload, Mapping) else type(payload).__name__
        raise CFNetCheckpointError(f"{path}: not a CFNet checkpoint (expected a dict with a 'model' state dict, "
                                   f"found {found})")
    model = payload["model"]
    if not isinstance(model, Mapping):
        raise CFNetCheckpointError(f"{path}: not a CFNet checkpoint ('model' is a {type(model).__name__}, "
                                   "not a state dict)")
    state: dict[str, torch.Tensor] = {}
    for name, value in model.items():
        if not isinstance(value, torch.Tensor):
            raise CFNetCheckpointError(f"{path}: not a CFNet checkpoint ('model' entry {name!r} is a "
                                       f"{type(value).__name__}, not a tensor)")
        state[str(name).removeprefix(PARALLEL_PREFIX)] = value
    extra = {f"source_{key}": payload[key] for key in ("epoch",) if isinstance(payload.get(key), (int, float))}
    return state, extra


def _build_network(activation: str, max_disp: int) -> UCFNet:
    """A UCFNet at width 1.0 whose tensors without a CFNet counterpart start from a fixed seed."""
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(INIT_SEED)
        network = UCFNet(max_disp=max_disp, width=1.0, activation=activation)
    if network.refinement is not None:
        network.refinement.reset_residual()  # the refinement starts as the identity
    return network


def _reorder_volume_channels(weight: torch.Tensor, groups: int, concat: int) -> torch.Tensor:
    """First 3D conv of a volume: CFNet's input channels [gwc, concat_l, concat_r(, d)] → ucfnet's
    [concat_l, concat_r, gwc(, d)]."""
    end = groups + 2 * concat
    return torch.cat((weight[:, groups:end], weight[:, :groups], weight[:, end:]), dim=1)


def _transforms(network: UCFNet) -> dict[str, tuple[str, Transform]]:
    """ucfnet module → (description, function of the CFNet tensor) for the tensors not copied as they are."""
    plan = network.features.plan
    rules: dict[str, tuple[str, Transform]] = {
        module: ("negated (CFNet: softmax(+cost), ucfnet: softmax(-cost))", torch.neg) for module in layout.OUTPUT_CONVS
    }
    for module, scale in layout.VOLUME_ENTRY_CONVS.items():
        groups, concat = plan[scale].groups, plan[scale].concat_channels

        def reorder(weight: torch.Tensor, groups: int = groups, concat: int = concat) -> torch.Tensor:
            return _reorder_volume_channels(weight, groups, concat)

        rules[module] = (f"input channels reordered: CFNet [gwc {groups}, concat {concat}+{concat}] → "
                         f"ucfnet [concat {concat}+{concat}, gwc {groups}]", reorder)
    return rules


def _check_tensor(source: str, name: str, tensor: torch.Tensor, target: torch.Tensor, ucfnet_name: str) -> None:
    if tensor.shape != target.shape:
        raise CFNetCheckpointError(
            f"{source}: not a CFNet SceneFlow checkpoint: tensor {PARALLEL_PREFIX}{name} has shape {_shape(tensor)},"
            f" CFNet's (ucfnet's {ucfnet_name}) is {_shape(target)}"
        )
    if tensor.is_floating_point() != target.is_floating_point():
        raise CFNetCheckpointError(
            f"{source}: not a CFNet SceneFlow checkpoint: tensor {PARALLEL_PREFIX}{name} is {tensor.dtype},"
            f" expected {target.dtype}"
        )
    if tensor.is_floating_point() and not bool(torch.isfinite(tensor).all()):
        raise CFNetCheckpointError(f"{source}: tensor {PARALLEL_PREFIX}{name} holds non-finite values")


def convert_cfnet_state(
    cfnet_state: Mapping[str, torch.Tensor],
    *,
    activation: str = "mish",
    max_disp: int = DEFAULT_MAX_DISP,
    source: str = "CFNet state dict",
) -> CFNetImport:
    """Map CFNet's tensors (names without ``module.``) onto a new ``UCFNet(width=1.0)``.

    Args:
        cfnet_state: CFNet's state dict, as :func:`read_cfnet_checkpoint` returns it.
        activation: ``"mish"`` (CFNet's main model) or ``"relu"`` (its ``models/relu`` variant);
            the file cannot tell them apart, both have the same tensors.
        max_disp: the ucfnet network's disparity range (no tensor depends on it).
        source: how errors name the input (the file path).

    Raises:
        CFNetCheckpointError: naming the first tensor that is not CFNet's (unknown name, wrong
            shape or dtype, non-finite values) or the first CFNet tensor missing.
    """
    if activation not in ACTIVATIONS:
        raise InvalidInputError(f"activation must be one of {ACTIVATIONS}, got {activation!r}")
    network = _build_network(activation, max_disp)
    state = network.state_dict()
    names = layout.tensor_names(state)
    transforms = _transforms(network)
    mapped: dict[str, str] = {}
    transformed: dict[str, str] = {}
    unused: list[Unmapped] = []
    for name, tensor in cfnet_state.items():
        reason = layout.unused_reason(name)
        if reason is not None:
            unused.append(Unmapped(name, reason))
            continue
        if name not in names:
            raise CFNetCheckpointError(
                f"{source}: not a CFNet SceneFlow checkpoint: tensor {PARALLEL_PREFIX}{name} is not part of"
                " CFNet's layout (models/cfnet.py with use_concat_volume=True)"
            )
        ucfnet_name = names[name]
        target = state[ucfnet_name]
        _check_tensor(source, name, tensor, target, ucfnet_name)
        module = ucfnet_name.rpartition(".")[0]
        if module in transforms:
            description, function = transforms[module]
            tensor = function(tensor)
            transformed[ucfnet_name] = description
        with torch.no_grad():
            target.copy_(tensor.to(target.dtype))
        mapped[ucfnet_name] = name
    for cfnet_name, ucfnet_name in names.items():
        if ucfnet_name not in mapped:
            raise CFNetCheckpointError(
                f"{source}: not a complete CFNet SceneFlow checkpoint: tensor {PARALLEL_PREFIX}{cfnet_name}"
                f" (for ucfnet's {ucfnet_name}) is missing"
            )
    left_at_init = []
    for ucfnet_name in state:
        if ucfnet_name in mapped:
            continue
        reason = layout.left_at_init_reason(ucfnet_name)
        if reason is None:
            raise LookupError(f"no CFNet rule fills ucfnet's {ucfnet_name}")
        left_at_init.append(Unmapped(ucfnet_name, reason))
    mapped = {name: mapped[name] for name in state if name in mapped}  # in ucfnet's order
    scalars = {ucfnet: float(state[ucfnet].item()) for ucfnet in layout.LEARNED_SCALARS.values()}
    return CFNetImport(network.eval(), dict(state), source, activation, mapped, transformed, unused, left_at_init,
                       scalars)


def check_output_path(out: str | os.PathLike[str], source: str | os.PathLike[str] | None = None) -> Path:
    """Refuse an ``--out`` that is a directory, the source file itself, or in a place that cannot be written."""
    out = Path(out)
    if out.is_dir():
        raise InputFileError(f"--out {out}: is a directory; give the path of the checkpoint file to write")
    if source is not None and out.exists() and out.resolve() == Path(source).resolve():
        raise InputFileError(f"--out {out}: is the CFNet checkpoint being read; write elsewhere")
    parent = out.parent
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent
    if not parent.is_dir():
        raise InputFileError(f"--out {out}: {parent} is not a directory")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise InputFileError(f"--out {out}: {parent} is not writable")
    return out


def convert_cfnet_checkpoint(
    checkpoint: str | os.PathLike[str],
    *,
    activation: str = "mish",
    max_disp: int = DEFAULT_MAX_DISP,
) -> CFNetImport:
    """The CFNet checkpoint file ``checkpoint`` converted in memory (what :func:`import_cfnet`
    writes, and what the ``pretrain`` stage starts from with ``pretrain.init_format: cfnet``), with
    the file's SHA-256 in its ``meta``.

    Raises:
        CFNetCheckpointError: ``checkpoint`` is not a CFNet checkpoint.
        InvalidInputError: ``activation`` is not one of :data:`ACTIVATIONS`.
    """
    cfnet_state, extra = read_cfnet_checkpoint(checkpoint)
    result = convert_cfnet_state(cfnet_state, activation=activation, max_disp=max_disp, source=str(checkpoint))
    result.sha256 = file_checksum(checkpoint)
    result.extra.update(extra)
    return result


def import_cfnet(
    checkpoint: str | os.PathLike[str],
    out: str | os.PathLike[str],
    *,
    activation: str = "mish",
    max_disp: int = DEFAULT_MAX_DISP,
) -> CFNetImport:
    """Convert the CFNet checkpoint ``checkpoint`` and write it to ``out`` as a ucfnet checkpoint.

    The output is written atomically and only once every tensor checked out; its ``meta``
    records the source file, its SHA-256, the activation and both unmapped lists with reasons.

    Raises:
        CFNetCheckpointError: ``checkpoint`` is not a CFNet checkpoint.
        InputFileError: ``out`` is a directory or cannot be written.
    """
    out = check_output_path(out, checkpoint)
    result = convert_cfnet_checkpoint(checkpoint, activation=activation, max_disp=max_disp)
    try:
        save_checkpoint(out, stereo=result.network, meta=result.meta())
    except OSError as error:
        raise InputFileError(f"--out {out}: cannot be written ({error})") from error
    return result


def _table(title: str, rows: list[tuple[str, str]], header: tuple[str, str]) -> list[str]:
    width = max(len(header[0]), *(len(name) for name, _ in rows)) if rows else len(header[0])
    lines = [f"{title} ({len(rows)})"]
    if rows:
        lines.append(f"  {header[0]:<{width}}  {header[1]}")
        lines += [f"  {name:<{width}}  {text}" for name, text in rows]
    return lines


def format_summary(result: CFNetImport, out: str | os.PathLike[str] | None = None) -> str:
    """The mapping summary ``ucfnet import-cfnet`` prints: counts, the transformed tensors, and every
    unmapped tensor in both directions with its reason."""
    cfnet_total = len(result.mapped) + len(result.unused)
    ucfnet_total = len(result.mapped) + len(result.left_at_init)
    scalars = ", ".join(f"{name} = {value:.6g} (CFNet {result.mapped[name]})" for name, value in result.scalars.items())
    lines = [
        f"CFNet checkpoint  {result.source}",
        f"sha256            {result.sha256 or '-'}",
        f"activation        {result.activation}",
        f"mapped            {len(result.mapped)} of {cfnet_total} CFNet tensors → {len(result.mapped)} of"
        f" {ucfnet_total} ucfnet tensors",
        f"learned scalars   {scalars}",
    ]
    if out is not None:
        lines.append(f"written           {out}")
    lines.append("")
    lines += _table("transformed on the way", sorted(result.transformed.items()), ("ucfnet tensor", "what"))
    lines.append("")
    lines += _table("CFNet tensors with no ucfnet counterpart", [(u.name, u.reason) for u in result.unused],
                    ("CFNet tensor", "reason"))
    lines.append("")
    lines += _table("ucfnet tensors left at initialisation", [(u.name, u.reason) for u in result.left_at_init],
                    ("ucfnet tensor", "reason"))
    return "\n".join(lines)
