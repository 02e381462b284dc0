"""Mean ± std over seeds: the experiments of ``dvc exp show --json`` grouped by everything but the seed.

A seed changes the initialisation, the data order and the augmentations, not the data, so the
spread of a metric over seeds is the run-to-run noise an effect has to exceed. Experiments whose
params differ only in ``common.seed`` (and ``common.num_threads``, a speed knob DVC does not track)
form one *variant* (for example the default label sources and the paper's area filter); each
variant's metrics are reduced to mean, sample standard deviation
and count. ``ucfnet seeds`` prints the tables (round table, teacher comparison, AUCs, mono).
"""

from __future__ import annotations

import json
import math
import statistics
import subprocess
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from ucfnet.config import RoundParams
from ucfnet.errors import InputFileError
from ucfnet.headline import headline_metric
from ucfnet.mono.kinds import MONO_KINDS

SEED_KEY = "common.seed"
NOT_A_VARIANT = frozenset({SEED_KEY, "common.num_threads"})  # runs of one method differ in these
ROUND_MODELS = ("pretrained", "r1", "r2", "sgbm")
ROUND_STEPS = (("pretrained", "r1"), ("r1", "r2"), ("pretrained", "r2"))
AUC_SOURCES = ("U_area", "U_pixel", "LRC")


@dataclass(frozen=True)
class Experiment:
    """One experiment (or the workspace): flattened params and its metrics files."""

    name: str
    params: Mapping[str, Any]
    metrics: Mapping[str, Any]
    #: the figures already flattened (an experiment read back from a seeds file): they replace the metrics'
    figures: Mapping[str, float] | None = None

    @property
    def seed(self) -> Any:
        return self.params.get(SEED_KEY)


def _flatten(tree: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    flat: dict[str, Any] = {}
    for key, value in tree.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            flat.update(_flatten(value, f"{name}."))
        else:
            flat[name] = json.dumps(value) if isinstance(value, list) else value
    return flat


def _experiment(entry: Mapping[str, Any], name: str | None) -> Experiment | None:
    data = entry.get("data") or {}
    params = (data.get("params") or {}).get("params.yaml", {}).get("data")
    metrics = {path: payload.get("data") for path, payload in (data.get("metrics") or {}).items()
               if isinstance(payload, Mapping) and payload.get("data") is not None}
    if not params or not metrics:
        return None
    return Experiment(name or entry.get("name") or str(entry.get("rev", ""))[:7], _flatten(params), metrics)


def experiments_from_exp_show(payload: Sequence[Mapping[str, Any]]) -> list[Experiment]:
    """Every finished experiment in ``dvc exp show --json`` output (the workspace, commits and
    queued, running or failed experiments left out)."""
    found = []
    for commit in payload:
        for experiment in commit.get("experiments") or []:
            state = (experiment.get("executor") or {}).get("state")
            if state not in (None, "success"):
                continue  # queued, running or failed: its figures are not its own (yet)
            for rev in experiment.get("revs") or []:
                if rev.get("error"):
                    continue
                parsed = _experiment(rev, experiment.get("name") or rev.get("name"))
                if parsed is not None:
                    found.append(parsed)
    return found


def run_exp_show() -> list[Mapping[str, Any]]:
    """``dvc exp show --json --all-commits`` of the repository in the working directory (queued
    experiments keep the commit they were queued on, so experiments of earlier commits count too)."""
    try:
        done = subprocess.run(["dvc", "exp", "show", "--json", "--all-commits"], check=True, capture_output=True,
                              text=True)
    except (OSError, subprocess.CalledProcessError) as error:
        detail = getattr(error, "stderr", "") or str(error)
        raise InputFileError(f"`dvc exp show --json` failed: {detail.strip()}") from error
    return json.loads(done.stdout)


def variant_of(experiment: Experiment, varying: Iterable[str]) -> str:
    """The variant label: the values of the params that vary across experiments."""
    parts = [f"{key}={experiment.params.get(key)}" for key in varying]
    return ", ".join(parts) or "default"


def varying_params(experiments: Sequence[Experiment]) -> list[str]:
    """Params whose value differs between experiments, other than the seed and the thread count."""
    keys = sorted({k for e in experiments for k in e.params} - NOT_A_VARIANT)
    return [k for k in keys if len({json.dumps(e.params.get(k)) for e in experiments}) > 1]


def quantities(experiment: Experiment) -> dict[str, float]:
    """The figures the seed tables show, by a flat name (``eval/<target>/<model>/<metric>``, …).

    ``step/<target>/<a> → <b>`` is one seed's change of the headline from model a to model b: its
    spread over seeds is the paired noise a round's effect has to exceed."""
    if experiment.figures is not None:
        return dict(experiment.figures)
    out: dict[str, float] = {}
    for target, per_model in (experiment.metrics.get("metrics/evaluate.json") or {}).items():
        for model, values in per_model.items():
            for metric, value in values.items():
                out[f"eval/{target}/{model}/{metric}"] = value
        for before, after in ROUND_STEPS:
            pair = [(per_model.get(m) or {}).get(headline_metric(target)) for m in (before, after)]
            if all(isinstance(v, (int, float)) for v in pair):
                out[f"step/{target}/{before} → {after}"] = pair[1] - pair[0]
    for target, per_source in (experiment.metrics.get("metrics/sparsification.json") or {}).items():
        for source, value in per_source.items():
            out[f"auc/{target}/{source}"] = value
    for kind, values in (experiment.metrics.get("metrics/mono.json") or {}).items():
        if isinstance(values, Mapping):
            for metric, value in values.items():
                out[f"mono/{kind}/{metric}"] = value
    return {k: float(v) for k, v in out.items() if isinstance(v, (int, float)) and not isinstance(v, bool)}


@dataclass
class Spread:
    """Mean, sample standard deviation (0 for one value) and count of one figure over seeds."""

    values: list[float] = field(default_factory=list)

    @property
    def mean(self) -> float:
        return statistics.fmean(self.values) if self.values else math.nan

    @property
    def std(self) -> float:
        return statistics.stdev(self.values) if len(self.values) > 1 else 0.0

    def __str__(self) -> str:
        if not self.values:
            return "—"
        return f"{self.mean:.2f} ± {self.std:.2f} ({len(self.values)})"


def spreads(experiments: Sequence[Experiment]) -> dict[str, dict[str, Spread]]:
    """``{variant: {figure: Spread}}`` over the seeds of each variant."""
    varying = varying_params(experiments)
    grouped: dict[str, dict[str, Spread]] = {}
    for experiment in experiments:
        per = grouped.setdefault(variant_of(experiment, varying), {})
        for name, value in quantities(experiment).items():
            if math.isfinite(value):
                per.setdefault(name, Spread()).values.append(value)
    return grouped


def _targets(grouped: Mapping[str, Mapping[str, Spread]]) -> list[str]:
    return sorted({name.split("/")[1] for per in grouped.values() for name in per if name.startswith("eval/")})


def _variant_table(grouped: Mapping[str, Mapping[str, Spread]], row_name: str, rows: Sequence[str],
                   columns: Sequence[str], labels: Sequence[str], figure: Callable[[str, str], str]) -> str:
    """Markdown: one line per variant and row whose cells ``figure(row, column)`` name a figure
    (columns headed by ``labels``); lines without any figure are left out."""
    lines = [f"| variant | {row_name} | " + " | ".join(labels) + " |", "|---|---|" + "---|" * len(columns)]
    for variant, per in grouped.items():
        for row in rows:
            cells = [str(per.get(figure(row, column), Spread())) for column in columns]
            if any(c != "—" for c in cells):
                lines.append(f"| {variant} | {row} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def round_table(grouped: Mapping[str, Mapping[str, Spread]]) -> str:
    """Markdown: per variant and model, each target's headline (motorcycle bad-2, others D1), mean ± std (n)."""
    targets = _targets(grouped)
    return _variant_table(grouped, "model", ROUND_MODELS, targets, [f"{t} {headline_metric(t)}" for t in targets],
                          lambda m, t: f"eval/{t}/{m}/{headline_metric(t)}")


def step_table(grouped: Mapping[str, Mapping[str, Spread]]) -> str:
    """Markdown: per variant, each round's change of each target's headline, paired per seed."""
    targets = _targets(grouped)
    return _variant_table(grouped, "step", [f"{a} → {b}" for a, b in ROUND_STEPS], targets,
                          [f"{t} {headline_metric(t)} change" for t in targets], lambda step, t: f"step/{t}/{step}")


def teacher_table(grouped: Mapping[str, Mapping[str, Spread]]) -> str:
    """Markdown: each model's bad-2 on the pixels SGBM keeps, per target."""
    targets = _targets(grouped)
    return _variant_table(grouped, "model", ROUND_MODELS[:3], targets, [f"{t} bad2 on SGBM's pixels" for t in targets],
                          lambda m, t: f"eval/{t}/{m}/bad2_on_sgbm_pixels")


def auc_table(grouped: Mapping[str, Mapping[str, Spread]]) -> str:
    """Markdown: the sparsification AUC of each uncertainty source (pretrained model), per target."""
    return _variant_table(grouped, "target", _targets(grouped), AUC_SOURCES, [f"AUC {s}" for s in AUC_SOURCES],
                          lambda t, s: f"auc/{t}/{s}")


def mono_table(grouped: Mapping[str, Mapping[str, Spread]]) -> str:
    """Markdown: monocular AbsRel and RMSE by the labels it trained on."""
    lines = ["| variant | mono trained on | AbsRel | RMSE (m) |", "|---|---|---|---|"]
    for variant, per in grouped.items():
        for kind in MONO_KINDS:
            abs_rel, rmse = per.get(f"mono/{kind}/abs_rel", Spread()), per.get(f"mono/{kind}/rmse", Spread())
            if abs_rel.values:
                lines.append(f"| {variant} | {kind} | {abs_rel} | {rmse} |")
    return "\n".join(lines)


def seeds_payload(experiments: Sequence[Experiment]) -> dict[str, Any]:
    """The seed tables as data (``metrics/seeds.json``): each experiment's name, seed and params,
    and per variant every figure's mean, sample std, count and values, the generated README tables'
    source."""
    if not experiments:
        raise InputFileError("no finished experiment with params and metrics in `dvc exp show`")
    varying = varying_params(experiments)
    return {
        "experiments": [{"name": e.name, "seed": e.seed, "variant": variant_of(e, varying), "params": dict(e.params),
                         "figures": quantities(e)} for e in experiments],
        "variants": {variant: {name: {"mean": spread.mean, "std": spread.std, "n": len(spread.values),
                                      "values": spread.values} for name, spread in sorted(per.items())}
                     for variant, per in spreads(experiments).items()},
    }


def experiments_from_payload(payload: Mapping[str, Any]) -> list[Experiment]:
    """The experiments of a :func:`seeds_payload` (a committed ``metrics/seeds.json``), figures and
    all, so a later ``ucfnet seeds --keep`` can add new seeds after the old ones' DVC experiments
    are gone. A file written before experiments carried their figures gives each experiment the
    values of its variant in experiment order (as :func:`per_seed` pairs them)."""
    experiments = list(payload.get("experiments") or [])
    variants = payload.get("variants") or {}
    found = []
    for entry in experiments:
        figures = entry.get("figures")
        if figures is None:
            same = [e for e in experiments if e.get("variant") == entry.get("variant")]
            position = same.index(entry)
            figures = {name: spread["values"][position]
                       for name, spread in (variants.get(entry.get("variant")) or {}).items()
                       if len(spread.get("values") or []) == len(same)}
        found.append(Experiment(entry["name"], dict(entry.get("params") or {}), {}, dict(figures)))
    return found


def ran_value(ran: Mapping[str, Any], key: str) -> Any:
    """The value of ``key`` an experiment ran (``ran``: its flat params): its own, or for a round
    option added after it ran (``rounds.rK.l2sp``, or a key of a section, ``rounds.rK.teacher.maps``)
    that option's schema default; None when neither."""
    if key in ran:
        return ran[key]
    parts = key.split(".")
    field = RoundParams.model_fields.get(parts[2]) if len(parts) >= 3 and parts[0] == "rounds" else None
    if field is None or field.is_required():
        return None
    value = field.get_default(call_default_factory=True)
    for part in parts[3:]:
        value = getattr(value, part, None)
    return value


def default_variant(payload: Mapping[str, Any], params: Mapping[str, Any]) -> str | None:
    """The variant of a :func:`seeds_payload` whose experiments ran ``params`` (a parsed params.yaml)
    but for the seed and the thread count; None when no variant did. A round option an experiment
    predates counts as its default."""
    flat = _flatten(params)
    for experiment in payload.get("experiments") or []:
        ran = experiment.get("params") or {}
        if all(flat.get(key) == ran_value(ran, key) for key in set(flat) | set(ran) if key not in NOT_A_VARIANT):
            return experiment.get("variant")
    return None


def per_seed(payload: Mapping[str, Any], variant: str, figure: str) -> dict[Any, float]:
    """``{seed: value}`` of one figure of one variant of a :func:`seeds_payload` (empty when a seed's
    value is missing, so values are never paired with the wrong seed)."""
    seeds = [e["seed"] for e in payload.get("experiments") or [] if e.get("variant") == variant]
    values = ((payload.get("variants") or {}).get(variant) or {}).get(figure, {}).get("values") or []
    return dict(zip(seeds, values)) if len(values) == len(seeds) else {}


def seed_report(experiments: Sequence[Experiment]) -> str:
    """Every seed table as one markdown document."""
    if not experiments:
        raise InputFileError("no finished experiment with params and metrics in `dvc exp show`"
                             " (run `dvc exp run --queue -S common.seed=N` and `dvc queue start` first)")
    grouped = spreads(experiments)
    names = ", ".join(f"{e.name} (seed {e.seed})" for e in experiments)
    return "\n\n".join([
        f"Experiments: {names}. Figures are mean ± sample std (number of seeds).",
        "### Target error per round\n\n" + round_table(grouped),
        "### Round steps, paired per seed (negative: the later model is better)\n\n" + step_table(grouped),
        "### Every model on the pixels SGBM keeps\n\n" + teacher_table(grouped),
        "### Sparsification AUC\n\n" + auc_table(grouped),
        "### Monocular depth\n\n" + mono_table(grouped),
    ]) + "\n"
