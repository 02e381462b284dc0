"""Releases of the pre-training campaign: the EMA of its committed state, shipped as the weights.

A release is cut at a point declared in advance, never picked on a metric: there is no step to
choose, only the campaign's latest committed state (an interim release, declared in issue 46:
"now", and the schedule's end). :func:`cut_release`

* writes the EMA network as ``weights/ucfnet-campaign-step<STEP>-w<WIDTH>.pt`` (a plain
  checkpoint, whole-payload SHA-256 inside),
* writes ``weights/release.json``, the one home of the release's facts (file, SHA-256, step,
  pieces, wall time, machines, commits, the zero-shot metrics of that step's log line, why this
  step), from which ``ucfnet results`` generates the model card's release table,
* points ``pretrain.init_checkpoint`` in ``params.yaml`` at the file (one line rewritten, its
  comments kept), so the default pipeline starts from it.
"""

from __future__ import annotations

import json
import re
import subprocess
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from ucfnet.errors import ConfigError
from ucfnet.io.atomic import atomic_path
from ucfnet.io.checkpoints import load_checkpoint, save_checkpoint
from ucfnet.io.checksums import file_checksum
from ucfnet.training.campaign import ema_model, read_log, start_or_resume

#: the release's record, beside the weights it names
RELEASE_FILE = "release.json"
#: the command that cuts a release (written on the card)
RELEASE_COMMAND = "ucfnet campaign --release"
_INIT_LINE = re.compile(r"^(  init_checkpoint:[ \t]*)(\S+)(.*)$", re.MULTILINE)
_PRETRAIN = re.compile(r"^pretrain:.*$", re.MULTILINE)
_TOP_LEVEL = re.compile(r"^\S", re.MULTILINE)


def release_name(step: int, width: float) -> str:
    """The shipped file's name: it carries the campaign step (``ucfnet-campaign-step06687-w0.25.pt``)."""
    return f"ucfnet-campaign-step{step:05d}-w{width:g}.pt"


def _uncommitted(paths: list[Path]) -> list[str]:
    """The paths among ``paths`` that differ from git's HEAD ([] outside a git work tree)."""
    try:
        result = subprocess.run(["git", "status", "--porcelain", "--", *map(str, paths)],
                                capture_output=True, text=True, timeout=30)
    except (OSError, subprocess.SubprocessError):
        return []
    if result.returncode != 0:  # not a git work tree: nothing to compare with
        return []
    return [line[3:] for line in result.stdout.splitlines() if line.strip()]


def release_reason(step: int, total_steps: int) -> str:
    """Why this step ships, as the card says it."""
    if step >= total_steps:
        return f"the schedule's end (step {step:,} of {total_steps:,}), the release declared when the campaign began"
    return (f"an interim release at the latest committed step ({step:,} of {total_steps:,}), a point declared"
            " in advance (issue 46: now, and the schedule's end); no checkpoint is picked on a metric")


def _init_line(text: str, params_path: Path) -> re.Match[str]:
    """The ``init_checkpoint:`` line of the ``pretrain:`` section of a params file."""
    section = _PRETRAIN.search(text)
    end = _TOP_LEVEL.search(text, section.end()) if section else None
    match = _INIT_LINE.search(text, section.end(), end.start() if end else len(text)) if section else None
    if match is None:
        raise ConfigError(f"{params_path}: no `pretrain.init_checkpoint` line to point at the release")
    return match


def point_params_at(params_path: Path, weights: str) -> None:
    """Rewrite ``pretrain.init_checkpoint`` in ``params_path`` to ``weights``, keeping its comment."""
    text = params_path.read_text(encoding="utf-8")
    match = _init_line(text, params_path)
    with atomic_path(params_path) as tmp:
        tmp.write_text(text[:match.start(2)] + weights + text[match.end(2):], encoding="utf-8")


def cut_release(folder: Path, weights_dir: Path, params_path: Path | None) -> dict[str, Any]:
    """Release the EMA of the campaign in ``folder`` (its committed state) into ``weights_dir``;
    return the release record. ``params_path`` (when given) is pointed at the file."""
    uncommitted = _uncommitted([folder])
    if uncommitted:
        raise ConfigError(f"campaign {folder}: {', '.join(uncommitted)} differ from the last commit; a release is"
                          " cut from the committed state (commit the campaign's state first)")
    if params_path is not None:  # before anything is written
        _init_line(params_path.read_text(encoding="utf-8"), params_path)
    config, state = start_or_resume(folder, Path("."))
    log = read_log(folder)
    if not log or int(log[-1]["step"]) != state.step:
        raise ConfigError(f"campaign {folder}: its log's last line is not of the state's step {state.step}"
                          " (a release carries that step's zero-shot metrics)")
    line = log[-1]
    model = ema_model(state).cpu()
    start = load_checkpoint(config.init_checkpoint) if config.init_checkpoint else None
    start_steps = int(start.meta.get("steps", 0)) if start is not None else 0
    name = release_name(state.step, float(model.config["width"]))
    out = weights_dir / name
    save_checkpoint(out, stereo=model, meta={
        "stage": "campaign-release", "campaign_step": state.step, "steps": start_steps + state.step,
        "pieces": state.pieces, "wall_s": round(state.wall_s, 1), "config": config.to_json(),
        "zero_shot": line.get("ema") or {},
    })
    record = {
        "file": name, "sha256": file_checksum(out), "size_bytes": out.stat().st_size,
        "command": RELEASE_COMMAND, "step": state.step, "total_steps": config.total_steps,
        "steps_before_campaign": start_steps, "started_from": config.init_checkpoint,
        "pieces": state.pieces, "wall_s": round(state.wall_s, 1),
        "machines": sorted({entry["machine"] for entry in log if entry.get("machine")}),
        "commits": list(dict.fromkeys(entry["code"] for entry in log if entry.get("code"))),
        "logged_at": line.get("time"), "zero_shot": line.get("ema") or {},
        "reason": release_reason(state.step, config.total_steps),
    }
    write_release(weights_dir / RELEASE_FILE, record)
    if params_path is not None:
        point_params_at(params_path, (weights_dir / name).as_posix())
    return record


def write_release(path: Path, record: Mapping[str, Any]) -> None:
    """Write the release record atomically."""
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(record, indent=2, sort_keys=True) + "\n", encoding="utf-8")


def read_release(path: Path) -> dict[str, Any] | None:
    """The release record at ``path`` (None when nothing was released yet)."""
    if not path.is_file():
        return None
    return json.loads(path.read_text(encoding="utf-8"))
