"""Training curves with DVCLive: one TSV per metric under ``<dir>/plots/metrics`` (``dvc plots`` reads them).

No Git or DVC side effects: no experiment is saved (``save_dvc_exp=False``), no ``dvc.yaml`` is
written (``dvcyaml=None``), and ``next_step`` (which writes VS Code signal files under ``.dvc/tmp``)
is never called — the step is set explicitly to the global optimiser step instead.
"""

from __future__ import annotations

import csv
import io
import json
from collections.abc import Mapping
from pathlib import Path

from ucfnet.io.atomic import atomic_write_text


def _truncate_tsv(path: Path, keep_below: int) -> None:
    """Drop rows logged at steps >= ``keep_below`` (written after the checkpoint we resume from)."""
    text = path.read_text(encoding="utf-8")
    rows = list(csv.reader(io.StringIO(text), delimiter="\t"))
    if not rows or "step" not in rows[0]:
        return
    column = rows[0].index("step")
    kept = [rows[0]] + [r for r in rows[1:] if len(r) > column and int(r[column]) < keep_below]
    if len(kept) == len(rows):
        return
    out = io.StringIO()
    csv.writer(out, delimiter="\t", lineterminator="\n").writerows(kept)
    atomic_write_text(path, out.getvalue())


def _drop_if_unreadable(path: Path) -> None:
    """DVCLive writes its summary in place; a run killed mid-write leaves JSON that resume cannot read."""
    try:
        if path.is_file():
            json.loads(path.read_text(encoding="utf-8"))
    except ValueError:
        path.unlink()


class TrainingLog:
    """Per-step metrics into a DVCLive directory (or nowhere when ``directory`` is None)."""

    def __init__(self, directory: str | Path | None, resume_step: int = 0) -> None:
        self._live = None
        if directory is None:
            return
        from dvclive import Live

        directory = Path(directory)
        resume = resume_step > 0 and directory.is_dir()
        if resume:
            for tsv in (directory / "plots" / "metrics").rglob("*.tsv"):
                _truncate_tsv(tsv, resume_step)
            _drop_if_unreadable(directory / "metrics.json")
        self._live = Live(str(directory), resume=resume, save_dvc_exp=False, dvcyaml=None)

    def log(self, step: int, metrics: Mapping[str, float]) -> None:
        """Append one row per metric at global step ``step``."""
        if self._live is None:
            return
        self._live.step = step
        for name, value in metrics.items():
            self._live.log_metric(name, float(value))

    def flush(self) -> None:
        """Write the summary (``metrics.json``: the latest value of each metric)."""
        if self._live is not None:
            self._live.make_summary()

    def close(self) -> None:
        if self._live is not None:
            self._live.end()
            self._live = None
