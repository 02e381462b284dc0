"""A faster student's start: a checkpoint's stereo network at fewer cascade hypothesis planes, and
optionally without its refinement module.

The planes of the 1/4 and 1/2 cascade stages (``model.cascade_planes``, the paper's 16 and 12) set
how many disparity hypotheses each stage's cost volume holds around the stage before's estimate. No
weight depends on them: the 3-D convolutions slide over the hypothesis axis. So a trained network
runs at fewer planes with the same tensors, faster, and less accurate until rounds re-train it
there. That is the narrower student of a distillation (docs/teacher.md): the released weights,
re-planned, learn from the released network's labels at its full planes.

Without the refinement (``refinement=False``), the student's disparity is its cascade's last stage,
and the module's weights are left out; the rounds' refinement phase then has nothing to train.

The area net is not carried over: it was trained on the σ of the source's planes, and the round's
``area_net`` stage trains the student's own. Rounds start from the written file through
``pretrain.init_checkpoint``, with ``model.cascade_planes`` set to the planes given here.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from ucfnet.errors import CheckpointError, InputFileError
from ucfnet.io.checkpoints import load_checkpoint, save_checkpoint, state_mismatch
from ucfnet.io.checksums import file_checksum
from ucfnet.models.stereo.network import UCFNet


@dataclass(frozen=True)
class StudentStart:
    """What :func:`write_student_start` wrote."""

    path: Path
    source_planes: list[int]
    planes: list[int]
    steps: int
    refinement: bool


def replanned(network: UCFNet, cascade_planes: Sequence[int], *, refinement: bool | None = None) -> UCFNet:
    """A copy of ``network`` at ``cascade_planes``, with the same weights (in eval mode); with
    ``refinement=False``, without the refinement module (None keeps the network's choice)."""
    keep = network.config["refinement"] if refinement is None else refinement
    if keep and not network.config["refinement"]:
        raise CheckpointError("the network has no refinement module to keep")
    config = {**network.config, "cascade_planes": list(cascade_planes), "refinement": keep}
    student = UCFNet(**config)
    state = {name: value for name, value in network.state_dict().items() if keep or not name.startswith("refinement.")}
    problem = state_mismatch(student.state_dict(), state)
    if problem:  # every weight is plane-free today; a future layer that is not must not load half-way
        raise CheckpointError(f"the network's weights do not fit cascade planes {list(cascade_planes)}: {problem}")
    student.load_state_dict(state)
    return student.eval()


def write_student_start(source: Path, out: Path, cascade_planes: Sequence[int], *,
                        refinement: bool | None = None) -> StudentStart:
    """Write ``source``'s stereo network at ``cascade_planes`` (``refinement=False``: without the
    refinement module) to ``out`` (atomically; ``source`` is never overwritten). Its metadata keeps the
    source's pre-training steps and names the source by path and SHA-256."""
    if out.resolve() == source.resolve():
        raise InputFileError(f"student {out}: the same file as --checkpoint; write the student elsewhere")
    checkpoint = load_checkpoint(source)
    if not isinstance(checkpoint.stereo, UCFNet):
        raise CheckpointError(f"checkpoint {source}: it holds no UCFNet stereo network to re-plan")
    student = replanned(checkpoint.stereo, cascade_planes, refinement=refinement)
    steps = int(checkpoint.meta.get("steps", 0))
    save_checkpoint(out, stereo=student, meta={
        "stage": "student", "steps": steps, "student_of": str(source),
        "student_of_sha256": file_checksum(source), "source_cascade_planes": checkpoint.stereo.config["cascade_planes"],
    })
    return StudentStart(out, list(checkpoint.stereo.config["cascade_planes"]), list(student.config["cascade_planes"]),
                        steps, student.config["refinement"])
