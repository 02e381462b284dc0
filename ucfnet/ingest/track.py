"""Put what an ingest committed under DVC (``dvc add``), before its inbox copies are removed."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

from ucfnet.ingest.paths import IngestError, IngestPaths

#: what a DVC-tracked ingest keeps under DVC inside the target folder (each with its own ``.dvc``
#: file, so the folder itself exists in every clone)
DVC_TRACKED = ("left", "right", "manifest.parquet")


def dvc_tracked(paths: IngestPaths, root: str | os.PathLike[str]) -> list[str]:
    """The target's entries of :data:`DVC_TRACKED` that exist, relative to the DVC project ``root``;
    empty outside a DVC project."""
    root = Path(root)
    present = [paths.target / name for name in DVC_TRACKED if (paths.target / name).exists()]
    if not (root / ".dvc").is_dir():
        return []
    return [os.path.relpath(path, root) for path in present]


def _dvc_reason(output: str) -> str:
    lines = [line.strip() for line in output.splitlines() if line.strip()]
    errors = [line for line in lines if line.startswith("ERROR")]
    return " ".join((errors or lines)[-3:]) or "no output"


def track_with_dvc(paths: IngestPaths, root: str | os.PathLike[str]) -> list[str]:
    """``dvc add`` the target's pairs and manifest (:data:`DVC_TRACKED`) in the DVC project ``root``
    and return what was added; outside a DVC project nothing is tracked. A failed ``dvc add`` is an
    :class:`IngestError` carrying DVC's own reason."""
    targets = dvc_tracked(paths, root)
    if not targets:
        return []
    result = subprocess.run(
        [sys.executable, "-m", "dvc", "add", *targets], cwd=root, capture_output=True, text=True,
        errors="replace", env={**os.environ, "DVC_NO_ANALYTICS": "1"}, check=False,
    )
    if result.returncode != 0:
        raise IngestError(
            f"dvc add {' '.join(targets)} failed in {root} (exit {result.returncode}):"
            f" {_dvc_reason(result.stdout + result.stderr)}; the pairs are in {paths.target} but not under"
            f" DVC, their inbox copies are kept and the next run retries"
        )
    return targets
