"""Resume checkpoints of the training stages, keyed by everything the run depends on."""

from __future__ import annotations

from pathlib import Path

from ucfnet.config import params_hash


def resume_path(stage_dir: Path, *fingerprints: object) -> Path:
    """The resume checkpoint of a training stage, keyed by what the run depends on.

    A changed param or input model gives another file, so a stale resume state is never picked up.
    """
    return stage_dir / f"resume-{params_hash({'parts': [str(part) for part in fingerprints]})}.pt"


def finish_training(resume: Path) -> None:
    """Drop the resume checkpoint once the stage's final model is written."""
    resume.unlink(missing_ok=True)
