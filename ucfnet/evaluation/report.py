"""The evaluation report: the paper's tables as plain GitHub-flavoured markdown, and report.md.

Every builder returns a :class:`Table` (title, columns, rows); :func:`write_report` renders the
tables and the PNG figures (relative links) into one ``report.md`` that reads on any Git host.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ucfnet.io.atomic import atomic_write_text

#: how each metric key is printed in a column header
METRIC_LABELS = {
    "epe": "EPE (px)",
    "d1_all": "D1_all (%)",
    "bad1": "bad-1.0 (%)",
    "bad2": "bad-2.0 (%)",
    "bad3": "bad-3.0 (%)",
    "bad2_on_sgbm_pixels": "bad-2.0 on SGBM's pixels (%)",
}
#: the metric of a model on the pixels the SGBM teacher keeps (see evaluation.teacher)
ON_SGBM_PIXELS = "bad2_on_sgbm_pixels"

#: the monocular metrics of the paper's Eigen-split table, in its column order
MONO_METRICS = (
    ("abs_rel", "AbsRel"),
    ("sq_rel", "SqRel"),
    ("rmse", "RMSE"),
    ("rmse_log", "RMSE log"),
    ("a1", "δ<1.25"),
    ("a2", "δ<1.25²"),
    ("a3", "δ<1.25³"),
)

#: uncertainty sources of the sparsification comparison, in the order the paper ranks them
SPARSIFICATION_SOURCES = ("U_area", "U_pixel", "U_pixel (final_stage)", "U_pixel (cascade)", "LRC", "SGBM+LRC",
                          "oracle")

MISSING = "–"


@dataclass
class Table:
    """One report table: a title, column headers and rows of cells (numbers, text or None)."""

    title: str
    columns: list[str]
    rows: list[list[Any]]
    caption: str = ""


@dataclass
class Figure:
    """One PNG figure of the report; ``path`` is made relative to the report when written."""

    title: str
    path: Path
    caption: str = ""


@dataclass
class PseudoLabelRow:
    """One round of the threshold-ablation table (means over the round's labelled images)."""

    round: str
    filter: str
    threshold: float
    label_d1: float | None
    label_epe: float | None
    density: float | None
    overlap: float | None
    adapted_d1: float | None = None
    n_images: int = 0


@dataclass
class RoundRow:
    """One iteration of the round table: which model, how its labels were filtered, its metrics."""

    iteration: int
    model: str
    filter: str | None = None
    threshold: float | None = None
    metrics: dict[str, dict[str, float]] = field(default_factory=dict)  # target -> metrics


def format_cell(value: Any, digits: int = 2) -> str:
    """A table cell: floats with ``digits`` decimals, missing/NaN as an en dash, pipes escaped."""
    if value is None:
        return MISSING
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        return MISSING if not math.isfinite(value) else f"{value:.{digits}f}"
    return str(value).replace("|", "\\|")


def markdown_table(table: Table, digits: int = 2) -> str:
    """The table as a GitHub-flavoured markdown pipe table (no title)."""
    header = "| " + " | ".join(format_cell(c) for c in table.columns) + " |"
    rule = "|" + "|".join(":---" if i == 0 else "---:" for i in range(len(table.columns))) + "|"
    lines = [header, rule]
    for row in table.rows:
        lines.append("| " + " | ".join(format_cell(cell, digits) for cell in row) + " |")
    return "\n".join(lines)


def metric_columns(headline: str) -> list[str]:
    """Metric keys shown per target: the headline first, then D1_all, EPE and bad-2 (no repeats)."""
    keys = [headline]
    for key in ("d1_all", "epe", "bad2"):
        if key not in keys:
            keys.append(key)
    return keys


def cross_domain_table(
    metrics: Mapping[str, Mapping[str, Mapping[str, float]]], headlines: Mapping[str, str]
) -> Table:
    """Rows = models, columns = each target's headline then D1_all/EPE/bad-2 (paper's Tab. 2).

    ``metrics`` is ``{target: {model: {metric: value}}}``; ``headlines`` ``{target: metric key}``.
    """
    targets = list(metrics)
    models: list[str] = []
    for per_model in metrics.values():
        models.extend(m for m in per_model if m not in models)
    keys = {}
    for target in targets:
        keys[target] = metric_columns(headlines[target])
        if any(ON_SGBM_PIXELS in values for values in metrics[target].values()):
            keys[target].append(ON_SGBM_PIXELS)
    columns = ["Model"]
    for target in targets:
        columns.extend(f"{target} {METRIC_LABELS[key]}" for key in keys[target])
    rows = []
    for model in models:
        row: list[Any] = [model]
        for target in targets:
            values = metrics[target].get(model, {})
            row.extend(values.get(key) for key in keys[target])
        rows.append(row)
    return Table(
        "Cross-domain and adaptation evaluation",
        columns,
        rows,
        "Every model on every target with ground truth; the first column of each target is the "
        "benchmark's headline metric (KITTI D1_all, Middlebury bad-2.0, ETH3D bad-1.0). Lower is better. "
        "Row sgbm: OpenCV SGBM with its left-right check, the proxy filters' teacher, its holes counted "
        "as errors; 'on SGBM's pixels': the same model scored only where SGBM gives a disparity. "
        "The motorcycle is Middlebury at quarter resolution: its bad-2.0 is about bad-8 at full resolution.",
    )


def pseudo_label_table(rows: Sequence[PseudoLabelRow]) -> Table:
    """The threshold-ablation table: filter, threshold, label quality and the adapted model's D1."""
    return Table(
        "Pseudo-labels per round",
        ["Round", "Filter", "Threshold", "Label D1_all (%)", "Label EPE (px)", "Density (%)",
         "Overlap (%)", "Adapted D1_all (%)", "Images"],
        [
            [r.round, r.filter, r.threshold, r.label_d1, r.label_epe, r.density, r.overlap,
             r.adapted_d1, r.n_images]
            for r in rows
        ],
        "Label D1/EPE: error of the kept pseudo-labels against ground truth; density: share of "
        "pixels kept; overlap: share of ground-truth pixels that received a label; adapted D1_all: "
        "the model trained on that round's labels, on the same target.",
    )


#: the label sources of ``label_sources.json`` in table order, and how each is printed
LABEL_SOURCES = {"sgbm": "SGBM (LRC)", "u_area": "U_area", "u_pixel": "U_pixel", "round_filter": "round's filter",
                 "network_on_round_filter": "the network on the filter's pixels",
                 "network_off_round_filter": "the network off the filter's pixels"}


def label_sources_table(sources: Mapping[str, Mapping[str, Mapping[str, Any]]]) -> Table:
    """Each label source of each round and target: its own cut, and at SGBM's and the round filter's
    densities (``sources``: round → target → :func:`ucfnet.evaluation.label_sources.compare_sources`)."""
    def pct(value: Any) -> Any:
        return None if value is None else 100.0 * value

    rows = []
    for round_name, targets in sources.items():
        for target, figures in targets.items():
            own = figures["own_cut"]
            at_sgbm, at_round = figures["at_sgbm_density"], figures["at_round_filter_density"]
            for key, label in LABEL_SOURCES.items():
                cut = own.get(key, {})
                sgbm_d, round_d = at_sgbm.get(key, {}), at_round.get(key, {})
                rows.append([round_name, target, label, pct(cut.get("density")), cut.get("label_d1_all"),
                             pct(sgbm_d.get("density")), sgbm_d.get("label_d1_all"),
                             pct(round_d.get("density")), round_d.get("label_d1_all")])
    return Table(
        "Label sources per round",
        ["Round", "Target", "Source", "Own cut: density (%)", "Own cut: label D1_all (%)",
         "At SGBM's density: density (%)", "label D1_all (%)", "At the round filter's density: density (%)",
         "label D1_all (%)"],
        rows,
        "What each confidence signal of the round's predicting model would label. Own cut: SGBM's 1 px "
        "left-right check, U_area < 0.2 (the paper's), the round's configured filter, and the predicting "
        "network's own disparity on the filter's pixels (what the labels add over the prediction) and on the "
        "pixels it leaves out (the errors no label reaches). At equal density: "
        "each source keeps its surest pixels (SGBM ranked by its left-right discrepancy, never beyond its "
        "coverage; U_area and U_pixel by the network's uncertainty) until it labels as many pixels as SGBM's "
        "own cut, or as the round's filter. Pixels of pairs with ground truth, pooled per target.",
    )


def target_scale_table(targets: Mapping[str, Mapping[str, Mapping[str, Any]]]) -> Table:
    """Each round's adaptation targets: pairs and the scale the network saw them at (``targets``:
    round → spec → ``{"n_pairs", "scale"}``, the ``targets`` of its ``predict.json``)."""
    rows = [[round_name, f"`{spec}`", entry.get("n_pairs"), entry.get("scale")]
            for round_name, specs in targets.items() for spec, entry in specs.items()]
    return Table("Adaptation targets per round", ["Round", "Target", "Pairs", "Scale"], rows,
                 "The scale each target's images were resized by before the network saw them: the spec's"
                 " ?scale=S, or the one ?scale=auto chose from its measured disparity range (the largest at"
                 " which it fits model.max_disp with 10 % headroom), once, in target_manifests.")


def round_table(rows: Sequence[RoundRow], headlines: Mapping[str, str]) -> Table:
    """The iteration table: iteration 0 is the pretrained model, k the model after round k."""
    targets = list(headlines)
    columns = ["Iteration", "Model", "Filter", "Threshold"]
    for target in targets:
        keys = [headlines[target]] if headlines[target] == "d1_all" else [headlines[target], "d1_all"]
        columns.extend(f"{target} {METRIC_LABELS[key]}" for key in keys)
    body = []
    for row in rows:
        cells: list[Any] = [row.iteration, row.model, row.filter, row.threshold]
        for target in targets:
            keys = [headlines[target]] if headlines[target] == "d1_all" else [headlines[target], "d1_all"]
            cells.extend(row.metrics.get(target, {}).get(key) for key in keys)
        body.append(cells)
    return Table("Metrics per round", columns, body,
                 "Iteration 0 is the pretrained model; iteration k is the model adapted in round k.")


def auc_ordering_holds(aucs: Mapping[str, float]) -> bool | None:
    """The paper's claim AUC(U_area) < AUC(U_pixel) < AUC(LRC); None when a source is missing."""
    needed = ("U_area", "U_pixel", "LRC")
    values = [aucs.get(name) for name in needed]
    if any(v is None or not math.isfinite(v) for v in values):
        return None
    return values[0] < values[1] < values[2]


def sparsification_table(aucs: Mapping[str, Mapping[str, float]]) -> Table:
    """AUC of every uncertainty source's sparsification curve per target (lower is better)."""
    known = [s for s in SPARSIFICATION_SOURCES if any(s in per for per in aucs.values())]
    extra = sorted({s for per in aucs.values() for s in per} - set(SPARSIFICATION_SOURCES))
    sources = known + extra
    return Table(
        "Sparsification AUC",
        ["Target", *(f"AUC {s}" for s in sources), "U_area < U_pixel < LRC"],
        [[target, *(per.get(s) for s in sources), auc_ordering_holds(per)] for target, per in aucs.items()],
        "Area under the D1_all-vs-removed-fraction curve when the most uncertain pixels are removed "
        "first (lower is better); the oracle removes the largest true errors first. U_pixel is the model's σ "
        "read-out (model.pixel_uncertainty), the one its filters and area net use; U_pixel (…) is the other.",
    )


def threshold_table(rows: Sequence[Sequence[Any]], model: str) -> Table:
    """The paper's threshold ablation: label quality of each filter over its threshold grid."""
    return Table(
        f"Pseudo-label threshold grid ({model})",
        ["Target", "Filter", "Threshold", "Label D1_all (%)", "Label EPE (px)", "Density (%)", "Overlap (%)"],
        [list(row) for row in rows],
        "Keep pixels with σ_pixel < t (pixel) or U_area < t (area), the paper's filters (best: pixel 0.9, "
        "area 0.2); pixel is the model's σ read-out (model.pixel_uncertainty) on its grid, pixel (…) the "
        "other read-out on its own (the paper's t for final_stage, 2–6 px for the larger cascade sum); sgbm "
        "keeps SGBM's disparity where its left-right check agrees within t px, sgbm_area the network's where "
        "SGBM-LRC (1 px) and the network agree within 1 px or U_area < t (classical proxies, not the paper's). "
        "Density and overlap are shares of the pixels with ground truth.",
    )


def mono_table(metrics: Mapping[str, Any]) -> Table:
    """The monocular metrics (Eigen et al.); a flat dict gives one row, a nested dict one per key."""
    if all(isinstance(v, Mapping) for v in metrics.values()):
        named = list(metrics.items())
    else:
        named = [("mono", metrics)]
    return Table(
        "Monocular depth (trained on pseudo-labels)",
        ["Model", *(label for _, label in MONO_METRICS)],
        [[name, *(values.get(key) for key, _ in MONO_METRICS)] for name, values in named],
        "AbsRel, SqRel, RMSE, RMSE log: lower is better; δ thresholds: higher is better. constant: the "
        "pseudo-labels' median depth at every pixel, the reference a trained network has to beat. Rows "
        "ending in _full train on the held-out images' labels too (the paper's transductive rows: no ground "
        "truth, but the scored images are seen); compare them with each other.",
    )


def _relative_link(path: Path, base: Path) -> str:
    return Path(os.path.relpath(Path(path).resolve(), base.resolve())).as_posix()


def render_report(
    out_dir: str | os.PathLike[str],
    tables: Sequence[Table],
    figures: Sequence[Figure],
    title: str = "UCFNet evaluation report",
    intro: str = "",
) -> str:
    """The markdown text of the report; figure links are relative to ``out_dir``."""
    base = Path(out_dir)
    parts = [f"# {title}", ""]
    if intro:
        parts += [intro, ""]
    for table in tables:
        parts += [f"## {table.title}", "", markdown_table(table), ""]
        if table.caption:
            parts += [f"*{table.caption}*", ""]
    if figures:
        parts += ["## Figures", ""]
    for figure in figures:
        parts += [f"### {figure.title}", "", f"![{figure.title}]({_relative_link(figure.path, base)})", ""]
        if figure.caption:
            parts += [f"*{figure.caption}*", ""]
    return "\n".join(parts)


def write_report(
    out_dir: str | os.PathLike[str],
    tables: Sequence[Table],
    figures: Sequence[Figure],
    title: str = "UCFNet evaluation report",
    intro: str = "",
) -> Path:
    """Write ``out_dir/report.md`` (atomically) and return its path."""
    path = Path(out_dir) / "report.md"
    atomic_write_text(path, render_report(out_dir, tables, figures, title, intro))
    return path
