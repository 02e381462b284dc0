"""The evaluate stage's engine: every model on every target, the pseudo-label and round tables,
sparsification curves, figures and the report (one checkpoint is scored by :mod:`.scoring`).
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from ucfnet.colorize import colorize_disparity, colorize_error, colorize_uncertainty
from ucfnet.data.formats import read_disparity
from ucfnet.data.pairs import StereoPair
from ucfnet.errors import CheckpointError, InputFileError
from ucfnet.evaluation.baselines import network_lrc
from ucfnet.evaluation.figures import Panel, example_grid, rounds_figure, sparsification_figure
from ucfnet.evaluation.inputs import SOURCE_LABELS, EvaluationInputs, RoundInputs, readout_source
from ucfnet.evaluation.report import (
    METRIC_LABELS,
    ON_SGBM_PIXELS,
    Figure,
    PseudoLabelRow,
    RoundRow,
    cross_domain_table,
    label_sources_table,
    mono_table,
    pseudo_label_table,
    round_table,
    sparsification_table,
    target_scale_table,
    threshold_table,
    write_report,
)
from ucfnet.evaluation.scoring import METRIC_KEYS, EvaluationResult, evaluate_pairs, pairs_with_ground_truth
from ucfnet.evaluation.sparsification import (
    PAPER_SWEEPS,
    PIXEL_SWEEPS,
    SparsificationCurve,
    oracle_curve,
    proxy_sweep,
    sparsification_curve,
    threshold_sweep,
)
from ucfnet.evaluation.teacher import SGBM_MODEL, TeacherReference
from ucfnet.headline import headline_metric
from ucfnet.inference.store import Prediction, read_prediction, read_prediction_table
from ucfnet.io.atomic import atomic_directory, atomic_write_text
from ucfnet.io.checkpoints import load_checkpoint
from ucfnet.io.jsonio import write_json
from ucfnet.metrics import ErrorCounts, error_counts, valid_ground_truth
from ucfnet.pseudo_labels.ledger import TARGETS_KEY
from ucfnet.pseudo_labels.store import read_label_table
from ucfnet.runtime.devices import resolve_device


@dataclass
class _Example:
    """What the example figure of one target needs, gathered while the models run."""

    pair: StereoPair
    left: np.ndarray | None = None
    gt: np.ndarray | None = None
    predictions: dict[str, Prediction] = field(default_factory=dict)


@dataclass
class _PixelPool:
    """Valid ground-truth pixels of one target, pooled over its images, for the sparsification
    curves: our prediction, SGBM's, and every uncertainty source's values at the same pixels."""

    gt: list[np.ndarray] = field(default_factory=list)
    pred: list[np.ndarray] = field(default_factory=list)
    sgbm_pred: list[np.ndarray] = field(default_factory=list)
    uncertainty: dict[str, list[np.ndarray]] = field(default_factory=dict)
    #: the ranked model's configured σ read-out, the one ``u_pixel`` holds
    readout: str = "final_stage"

    def add(self, source: str, values: np.ndarray) -> None:
        self.uncertainty.setdefault(source, []).append(np.asarray(values, dtype=np.float32))

    def curves(self, steps: int) -> dict[str, SparsificationCurve]:
        """Curves keyed like :data:`SOURCE_LABELS` (D1_all after removing the most uncertain first)."""
        if not self.gt:
            return {}
        gt, pred = np.concatenate(self.gt), np.concatenate(self.pred)
        out = {}
        for source in SOURCE_LABELS:
            if source == "oracle":
                out[source] = oracle_curve(pred, gt, steps=steps)
            elif source in self.uncertainty:
                ranked_pred = np.concatenate(self.sgbm_pred) if source == "sgbm_lrc" else pred
                out[source] = sparsification_curve(
                    ranked_pred, gt, np.concatenate(self.uncertainty[source]), "d1", steps
                )
        return out

    def threshold_rows(self) -> list[list[Any]]:
        """The paper's threshold grid (pixel σ, area 0.1…0.5), and the proxy filters' (sgbm LRC 0.5…2 px,
        sgbm_area 0.1…0.5) on the pooled pixels: filter, threshold, label D1 / EPE, density and overlap
        (both over ground-truth pixels). ``pixel`` is the configured σ read-out on its grid
        (:data:`PIXEL_SWEEPS`), ``pixel (<read-out>)`` each other read-out on its own."""
        if not self.gt:
            return []
        gt, pred = np.concatenate(self.gt), np.concatenate(self.pred)
        grids = [("pixel", "u_pixel", PIXEL_SWEEPS[self.readout])]
        grids += [(f"pixel ({name})", readout_source(name), thresholds) for name, thresholds in PIXEL_SWEEPS.items()
                  if name != self.readout]
        grids.append(("area", "u_area", PAPER_SWEEPS["area"]))
        rows, sweeps = [], []
        for method, source, thresholds in grids:
            if source in self.uncertainty:
                sweeps.append((method, threshold_sweep(pred, gt, np.concatenate(self.uncertainty[source]),
                                                       thresholds)))
        if "sgbm_lrc" in self.uncertainty:
            sgbm_pred, discrepancy = np.concatenate(self.sgbm_pred), np.concatenate(self.uncertainty["sgbm_lrc"])
            sweeps.append(("sgbm", proxy_sweep("sgbm", pred, gt, sgbm_pred, discrepancy)))
            if "u_area" in self.uncertainty:
                area = np.concatenate(self.uncertainty["u_area"])
                sweeps.append(("sgbm_area", proxy_sweep("sgbm_area", pred, gt, sgbm_pred, discrepancy, area)))
        for method, sweep in sweeps:
            rows += [[method, row.threshold, row.label_d1_all, row.label_epe, 100 * row.density, 100 * row.overlap]
                     for row in sweep.itertuples(index=False)]
        return rows


def _model_for_round(models: Mapping[str, Path], round_name: str) -> str | None:
    """The model adapted in a round: named like the round, or ``round <name>``."""
    for name in (round_name, f"round {round_name}"):
        if name in models:
            return name
    return None


def _pooled_over(rows: Sequence[dict[str, Any]], pair_ids: set[str], key: str) -> float:
    """Pixel-pooled metric over the per-pair rows whose pair is in ``pair_ids`` (exact for d1/bad-k:
    each per-pair percent is 100·count/n, so Σ percent·n / Σ n is the pooled percent)."""
    chosen = [r for r in rows if r["pair_id"] in pair_ids and r["n_pixels"] > 0]
    total = sum(r["n_pixels"] for r in chosen)
    if total == 0:
        return float("nan")
    return sum(r[key] * r["n_pixels"] for r in chosen) / total


def _label_quality_pooled(
    table: pd.DataFrame, base: Path, gt_pairs: Mapping[str, StereoPair]
) -> tuple[float | None, float | None, float | None]:
    """Label D1_all, label EPE and overlap (%) pooled over the pixels of the labelled pairs whose
    ground truth is being evaluated; None when the round labelled none of them."""
    counts, n_valid_gt = ErrorCounts(), 0
    for pair_id, name in zip(table["pair_id"], table["label_path"]):
        pair = gt_pairs.get(pair_id)
        if pair is None or pair.disparity is None:
            continue
        label, gt = read_disparity(base / name), read_disparity(pair.disparity)
        counts = counts.add(error_counts(label, gt, mask=valid_ground_truth(label)))
        n_valid_gt += int(valid_ground_truth(gt).sum())
    if n_valid_gt == 0:
        return None, None, None
    pooled = counts.as_metrics()
    finite = [v if math.isfinite(v) else None for v in (pooled["d1_all"], pooled["epe"])]
    return finite[0], finite[1], 100.0 * counts.n_pixels / n_valid_gt


def _pseudo_label_row(
    entry: RoundInputs,
    results: Mapping[str, Mapping[str, EvaluationResult]],
    models: Mapping[str, Path],
    gt_pairs: Mapping[str, StereoPair],
) -> PseudoLabelRow:
    """Summarise one round's labels.parquet: label quality pooled over its evaluated pairs, density
    over all its images, and the adapted D1 of the round's model on the pairs it labelled."""
    table = read_label_table(entry.labels_path)
    if table.empty:
        raise InputFileError(f"{entry.labels_path}: the pseudo-label table of round {entry.name!r} is empty")
    base = entry.labels_path if entry.labels_path.is_dir() else entry.labels_path.parent
    label_d1, label_epe, overlap = _label_quality_pooled(table, base, gt_pairs)
    pixels = table["height"].astype(float) * table["width"].astype(float)
    model = _model_for_round(models, entry.name)
    adapted = None
    if model is not None:
        ids = set(table["pair_id"])
        rows = [row for per_model in results.values() if model in per_model for row in per_model[model].pairs]
        value = _pooled_over(rows, ids, "d1_all")
        adapted = value if math.isfinite(value) else None
    return PseudoLabelRow(
        round=entry.name,
        filter=", ".join(sorted(set(table["filter"]))),
        threshold=float(table["threshold"].iloc[0]),
        label_d1=label_d1,
        label_epe=label_epe,
        density=100.0 * float(table["n_labelled"].sum() / pixels.sum()),
        overlap=overlap,
        adapted_d1=adapted,
        n_images=len(table),
    )


def _label_image(entry: RoundInputs, pair_id: str) -> np.ndarray | None:
    """A pair's stored pseudo-label of one round, or None when the round did not label it."""
    table = read_label_table(entry.labels_path)
    match = table[table["pair_id"] == pair_id]
    if match.empty:
        return None
    base = entry.labels_path if entry.labels_path.is_dir() else entry.labels_path.parent
    return read_disparity(base / match["label_path"].iloc[0])


def _round_prediction(entry: RoundInputs, pair_id: str) -> Prediction | None:
    """A pair's prediction from a round's prediction store, or None when it holds none."""
    if entry.predictions_dir is None:
        return None
    table = read_prediction_table(entry.predictions_dir)
    match = table[table["pair_id"] == pair_id]
    if match.empty:
        return None
    return read_prediction(entry.predictions_dir / match["npz"].iloc[0])


def _example_panels(example: _Example, models: Sequence[str], first_round: RoundInputs | None) -> list[Panel]:
    """The pseudo-label figure of one pair: inputs, uncertainties, label, errors before/after."""
    before, after = models[0], models[-1]
    first = example.predictions[before]
    gt = example.gt
    # One colour scale for every disparity panel (ground truth and the first prediction's bulk) so
    # the panels compare by eye.
    valid = valid_ground_truth(gt)
    upper = max(float(gt[valid].max()) if valid.any() else 0.0, float(np.percentile(first.disparity, 99)))
    # The uncertainties shown are those the first round filtered with, so they explain its label.
    filtered, origin = first, before
    stored = _round_prediction(first_round, example.pair.pair_id) if first_round is not None else None
    if stored is not None:
        filtered, origin = stored, f"{first_round.name} predictions"
    panels = [
        Panel("left image", example.left),
        Panel(f"disparity ({before})", colorize_disparity(first.disparity, upper)),
        Panel(f"error ({before})", colorize_error(first.disparity, gt)),
        Panel(f"pixel uncertainty σ ({origin})", colorize_uncertainty(filtered.sigma)),
    ]
    if filtered.area is not None:
        panels.append(Panel(f"area uncertainty U_area ({origin})", colorize_uncertainty(filtered.area, 1.0)))
    label = _label_image(first_round, example.pair.pair_id) if first_round is not None else None
    if label is not None:
        panels.append(Panel(f"pseudo-label ({first_round.name})", colorize_disparity(label, upper)))
        panels.append(Panel(f"pseudo-label error ({first_round.name})",
                            colorize_error(label, np.where(label > 0, gt, 0))))
    panels.append(Panel("ground truth", colorize_disparity(gt, upper)))
    if after != before:
        last = example.predictions[after]
        panels.append(Panel(f"disparity ({after})", colorize_disparity(last.disparity, upper)))
        panels.append(Panel(f"error ({after})", colorize_error(last.disparity, gt)))
    return panels


def _write_csv(path: Path, columns: Sequence[str], rows: Sequence[Sequence[Any]]) -> None:
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(columns)
    for row in rows:
        writer.writerow(["" if isinstance(v, float) and not math.isfinite(v) else v for v in row])
    atomic_write_text(path, buffer.getvalue())


def _add_teacher_metrics(metrics: dict[str, dict[str, dict[str, Any]]], teacher: TeacherReference,
                         target_pairs: Mapping[str, Sequence[StereoPair]]) -> None:
    """Each model's bad-2 on the pixels SGBM keeps, and SGBM's own row (holes are errors)."""
    for target, per in metrics.items():
        for model, values in per.items():
            on_kept = teacher.on_kept(target, model)
            if on_kept is not None:
                values[ON_SGBM_PIXELS] = on_kept["bad2"]
        own = teacher.sgbm_metrics(target, len(target_pairs[target]))
        if own is not None:
            per[SGBM_MODEL] = own


def run_evaluation(config: EvaluationInputs, out_dir: str | os.PathLike[str]) -> dict[str, Any]:
    """Evaluate every model on every target and write the evaluate stage's outputs.

    ``out_dir`` (replaced as a whole) receives ``metrics.json`` ({target: {model: metrics}}),
    ``sparsification.json`` ({target: {source: AUC}}), ``per_pair.csv``, DVC plots
    ``plots/sparsification_<target>.csv`` and ``plots/rounds.csv``, and a self-contained
    ``report/`` (``report.md`` linking ``report/figures/*.png`` relatively, so the folder can be
    copied anywhere). Returns the metrics, AUCs and paths written.
    """
    device = resolve_device(config.device)
    models = dict(config.models)
    model_names = list(models)
    settings = config.sparsification
    ranked_model = settings.model or model_names[0]
    steps = max(1, round(1.0 / settings.step))
    # Every input is checked before the first (slow) prediction.
    missing = [f"{name}: {path}" for name, path in models.items() if not path.is_file()]
    if missing:
        raise CheckpointError(f"evaluate: checkpoint(s) not found: {'; '.join(missing)}")
    for entry in config.rounds:
        read_label_table(entry.labels_path)
    mono = _read_mono_metrics(config.mono_metrics_path)
    target_pairs = {name: pairs_with_ground_truth(spec, config.data_root) for name, spec in config.targets}
    specs = dict(config.targets)
    headlines = {name: headline_metric(spec) for name, spec in config.targets}
    examples = {name: _Example(pairs[0]) for name, pairs in target_pairs.items()}
    pools = {name: _PixelPool() for name in target_pairs}
    results: dict[str, dict[str, EvaluationResult]] = {name: {} for name in target_pairs}
    teacher = TeacherReference(settings.sgbm_num_disparities, settings.sgbm_block_size) if settings.sgbm else None

    for model_name in model_names:
        checkpoint = load_checkpoint(models[model_name], device)
        for target, pairs in target_pairs.items():

            def on_prediction(pair, left, right, prediction, gt, valid, *, target=target, checkpoint=checkpoint,
                              model_name=model_name):
                example = examples[target]
                if pair.pair_id == example.pair.pair_id:
                    example.left, example.gt = left, gt
                    example.predictions[model_name] = prediction
                if teacher is not None:
                    teacher.score(target, model_name, pair, left, right, prediction.disparity, gt, valid)
                if model_name != ranked_model:
                    return
                pool = pools[target]
                pool.gt.append(gt[valid])
                pool.pred.append(prediction.disparity[valid])
                pool.readout = checkpoint.stereo.config["pixel_uncertainty"]
                pool.add("u_pixel", prediction.sigma[valid])
                for readout, sigma in prediction.sigmas.items():
                    if readout != pool.readout:
                        pool.add(readout_source(readout), sigma[valid])
                if prediction.area is not None:
                    pool.add("u_area", prediction.area[valid])
                if settings.lrc:
                    lrc = network_lrc(checkpoint, left, right, device, left_disparity=prediction.disparity,
                                      scale=pair.scale)
                    pool.add("lrc", lrc.discrepancy[valid])
                if teacher is not None:
                    sgbm = teacher.result(pair, left, right)
                    pool.sgbm_pred.append(sgbm.disparity[valid])
                    pool.add("sgbm_lrc", sgbm.discrepancy[valid])

            results[target][model_name] = evaluate_pairs(
                checkpoint, pairs, device, specs[target], config.non_occluded, on_prediction,
                exclude_beyond_max_disp=config.exclude_beyond_max_disp,
                # U_area feeds the curves (ranked model) and the example figure (first model) only.
                with_area=model_name in (ranked_model, model_names[0]),
            )

    curves = {target: pool.curves(steps) for target, pool in pools.items()}
    aucs = {target: {SOURCE_LABELS[s]: c.auc for s, c in per.items()} for target, per in curves.items()}
    metrics = {target: {m: r.summary() for m, r in per.items()} for target, per in results.items()}
    if teacher is not None:
        _add_teacher_metrics(metrics, teacher, target_pairs)
    gt_pairs = {pair.pair_id: pair for pairs in target_pairs.values() for pair in pairs}
    label_rows = [_pseudo_label_row(entry, results, models, gt_pairs) for entry in config.rounds]
    iteration_rows = _round_rows(model_names, config.rounds, label_rows, results)

    out_dir = Path(out_dir)
    with atomic_directory(out_dir) as tmp:
        write_json(tmp / "metrics.json", metrics)
        write_json(tmp / "sparsification.json", aucs)
        _write_csv(
            tmp / "per_pair.csv",
            ["target", "model", "pair_id", "left", "n_pixels", *METRIC_KEYS],
            [[t, m, row["pair_id"], row["left"], row["n_pixels"], *(row[k] for k in METRIC_KEYS)]
             for t, per in results.items() for m, r in per.items() for row in r.pairs],
        )
        for target, per in curves.items():
            if per:
                # Every source gets a column (blank when it is unavailable, e.g. no area net) so the
                # plot definitions in dvc.yaml stay valid.
                fractions = next(iter(per.values())).fractions
                _write_csv(
                    tmp / "plots" / f"sparsification_{target}.csv",
                    ["fraction_removed", *SOURCE_LABELS],
                    [[float(f), *(float(per[s].values[i]) if s in per else "" for s in SOURCE_LABELS)]
                     for i, f in enumerate(fractions)],
                )
        targets = list(target_pairs)
        _write_csv(
            tmp / "plots" / "rounds.csv",
            ["round_index", "model", *targets],
            [[row.iteration, row.model, *(row.metrics[t]["d1_all"] for t in targets)] for row in iteration_rows],
        )

        figures = []
        first_round = config.rounds[0] if config.rounds else None
        for target, example in examples.items():
            path = example_grid(
                tmp / "report" / "figures" / f"example_{target}.png",
                _example_panels(example, model_names, first_round), ncols=3,
                title=f"{target}: {example.pair.left.parent.name}/{example.pair.left.name}",
            )
            figures.append(Figure(f"Example: {target}", path,
                                  "Prediction, uncertainties, pseudo-label and errors before/after adaptation "
                                  "(errors clipped at 5 px; black = no ground truth or no label)."))
        if any(curves.values()):
            labelled = {t: {SOURCE_LABELS[s]: c for s, c in per.items()} for t, per in curves.items() if per}
            path = sparsification_figure(tmp / "report" / "figures" / "sparsification.png", labelled)
            figures.append(Figure("Sparsification curves", path,
                                  f"D1_all of the pixels left after removing the most uncertain first "
                                  f"({ranked_model}); lower curves and AUCs are better."))
        series = {}
        for target in targets:
            for key in dict.fromkeys([headlines[target], "d1_all"]):
                series[f"{target} {METRIC_LABELS[key]}"] = [row.metrics[target][key] for row in iteration_rows]
        path = rounds_figure(tmp / "report" / "figures" / "rounds.png", [row.model for row in iteration_rows], series)
        figures.append(Figure("Metrics per round", path, "Iteration 0 is the pretrained model."))

        tables = [cross_domain_table(metrics, headlines)]
        if label_rows:
            tables.append(pseudo_label_table(label_rows))
        sources = _read_label_sources(config.rounds)
        if sources:
            tables.append(label_sources_table(sources))
        scales = _read_target_scales(config.rounds)
        if scales:
            tables.append(target_scale_table(scales))
        tables.append(round_table(iteration_rows, headlines))
        if any(aucs.values()):
            tables.append(sparsification_table(aucs))
        sweep_rows = [[target, *row] for target, pool in pools.items() for row in pool.threshold_rows()]
        if sweep_rows:
            tables.append(threshold_table(sweep_rows, ranked_model))
        if mono is not None:
            tables.append(mono_table(mono))
        protocol = (" below the network's max disparity (not the benchmarks' protocol)"
                    if config.exclude_beyond_max_disp else ", as the benchmarks count them")
        intro = (
            f"Models: {', '.join(f'`{m}` ({models[m]})' for m in model_names)}. "
            f"Targets: {', '.join(f'`{t}` ({specs[t]})' for t in targets)}. "
            f"{'Non-occluded' if config.non_occluded else 'All'} pixels with valid ground truth{protocol}, "
            "pooled over every image of a target. See docs/evaluation.md."
        )
        write_report(tmp / "report", tables, figures, intro=intro)
    return {
        "metrics": metrics,
        "sparsification": aucs,
        "report": out_dir / "report" / "report.md",
        "figures": [out_dir / Path(f.path).relative_to(tmp) for f in figures],
    }


def _round_rows(
    model_names: Sequence[str],
    rounds: Sequence[RoundInputs],
    label_rows: Sequence[PseudoLabelRow],
    results: Mapping[str, Mapping[str, EvaluationResult]],
) -> list[RoundRow]:
    """Iteration 0 = the first model; iteration k = the model adapted in round k, when evaluated."""
    def metrics_of(model: str) -> dict[str, dict[str, float]]:
        return {t: per[model].summary() for t, per in results.items()}

    rows = [RoundRow(0, model_names[0], metrics=metrics_of(model_names[0]))]
    models = dict.fromkeys(model_names)
    for k, (entry, labels) in enumerate(zip(rounds, label_rows), start=1):
        model = _model_for_round(models, entry.name)
        if model is not None:
            rows.append(RoundRow(k, model, labels.filter, labels.threshold, metrics_of(model)))
    return rows


def _read_label_sources(rounds: Sequence[RoundInputs]) -> dict[str, Any]:
    """round → its ``label_sources.json``, for the rounds that have one."""
    return {entry.name: _read_json_object(Path(entry.label_sources_path), "label-source comparison of label_sources@rK")
            for entry in rounds if entry.label_sources_path is not None and Path(entry.label_sources_path).is_file()}


def _read_target_scales(rounds: Sequence[RoundInputs]) -> dict[str, Any]:
    """round → its targets' pairs and scales (``predict.json``'s ``targets``), for the rounds that list them."""
    scales = {}
    for entry in rounds:
        path = entry.predict_metrics_path
        if path is not None and Path(path).is_file():
            listed = _read_json_object(Path(path), "round metrics of predict@rK").get(TARGETS_KEY)
            if isinstance(listed, dict):
                scales[entry.name] = listed
    return scales


def _read_mono_metrics(path: Path | None) -> dict[str, Any] | None:
    if path is None:
        return None
    path = Path(path)
    if not path.is_file():
        raise InputFileError(f"{path}: file not found (expected the monocular metrics JSON of mono_train)")
    return _read_json_object(path, "monocular metrics")


def _read_json_object(path: Path, what: str) -> dict[str, Any]:
    try:
        payload = json.loads(path.read_text())
    except json.JSONDecodeError as error:
        raise InputFileError(f"{path}: not valid JSON ({error}); expected the {what}") from error
    if not isinstance(payload, dict):
        raise InputFileError(f"{path}: expected a JSON object of the {what}")
    return payload
