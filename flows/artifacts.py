"""Prefect artifacts of a pipeline run: the stage table, the metrics tables and the report images.

The UI shows them on the flow run's *Artifacts* tab (and under *Artifacts* in the sidebar, where
each key keeps its history across runs).
"""

from __future__ import annotations

import base64
import glob
import json
import logging
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from prefect.artifacts import create_markdown_artifact, create_table_artifact

from ucfnet.evaluation.report import Table, markdown_table

log = logging.getLogger(__name__)

STAGES_KEY = "ucfnet-pipeline-stages"
METRICS_KEY = "ucfnet-metrics"
IMAGES_KEY = "ucfnet-report-images"

#: images larger than this are linked by path instead of embedded (keeps the artifact small)
MAX_EMBEDDED_BYTES = 1_500_000


def _flatten(value: Any, prefix: str = "") -> dict[str, Any]:
    if isinstance(value, Mapping):
        flat: dict[str, Any] = {}
        for key, item in value.items():
            flat.update(_flatten(item, f"{prefix}{key}."))
        return flat
    if isinstance(value, list) and not all(isinstance(v, (int, float, str, bool)) for v in value):
        return {prefix[:-1]: json.dumps(value)}
    return {prefix[:-1]: value}


def metrics_table(data: Any, title: str) -> Table:
    """A table of a metrics JSON: a list of records is one row each, a mapping of mappings
    (``{"r1": {...}, "r2": {...}}``) one row a key, anything else one row; nesting is flattened
    into dotted column names."""
    if isinstance(data, list) and all(isinstance(item, Mapping) for item in data):
        rows = [_flatten(item) for item in data]
    elif isinstance(data, Mapping) and data and all(isinstance(item, Mapping) for item in data.values()):
        rows = [{"key": key, **_flatten(item)} for key, item in data.items()]
    else:
        rows = [_flatten(data, "value.") if not isinstance(data, Mapping) else _flatten(data)]
    columns: list[str] = []
    for row in rows:
        columns.extend(c for c in row if c not in columns)
    return Table(title=title, columns=columns, rows=[[row.get(c) for c in columns] for row in rows])


def metrics_markdown(root: Path, metrics_files: Sequence[str]) -> str | None:
    """Markdown of every metrics file that exists (``None`` when none does)."""
    sections = []
    for name in metrics_files:
        path = root / name
        if not path.is_file():
            log.info("metrics file %s not found; left out of the artifact", path)
            continue
        try:
            data = json.loads(path.read_text("utf-8"))
        except (OSError, ValueError) as error:
            log.warning("metrics file %s is not readable JSON (%s); left out of the artifact", path, error)
            continue
        sections.append(f"### {name}\n\n{markdown_table(metrics_table(data, name), digits=4)}")
    return "\n\n".join(sections) if sections else None


def images_markdown(root: Path, patterns: Sequence[str]) -> str | None:
    """Markdown embedding the report images (as data URIs, so the UI needs no file access)."""
    paths = sorted({Path(p) for pattern in patterns for p in glob.glob(os.fspath(root / pattern))})
    if not paths:
        return None
    parts = []
    for path in paths:
        label = path.relative_to(root).as_posix()
        size = path.stat().st_size
        if size > MAX_EMBEDDED_BYTES:
            parts.append(f"### {label}\n\n`{path}` ({size / 1e6:.1f} MB, too large to embed)")
            continue
        encoded = base64.b64encode(path.read_bytes()).decode("ascii")
        parts.append(f"### {label}\n\n![{label}](data:image/png;base64,{encoded})\n\n`{path}`")
    return "\n\n".join(parts)


def publish_pipeline_artifacts(
    root: Path, stage_runs: Sequence[Mapping[str, Any]], metrics_files: Sequence[str],
    image_patterns: Sequence[str],
) -> list[str]:
    """Create the run's artifacts; returns the keys created (missing inputs are skipped)."""
    create_table_artifact(
        [dict(run) for run in stage_runs], key=STAGES_KEY,
        description=f"DVC stages of {root}: ran, cached (DVC skipped it), failed or not run",
    )
    keys = [STAGES_KEY]
    metrics = metrics_markdown(root, metrics_files)
    if metrics is not None:
        create_markdown_artifact(metrics, key=METRICS_KEY, description="Round and evaluation metrics")
        keys.append(METRICS_KEY)
    images = images_markdown(root, image_patterns)
    if images is not None:
        create_markdown_artifact(images, key=IMAGES_KEY, description="Report figures")
        keys.append(IMAGES_KEY)
    return keys
