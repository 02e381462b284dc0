"""The results tables of the README, ``docs/results.md`` and the weights' card, generated from committed files.

A figure typed into prose goes stale with the next run; these tables cannot. Each lives in its
document between two markers::

    <!-- generated:NAME by `ucfnet results`: do not edit -->
    ...
    <!-- /generated:NAME -->

and :func:`render_blocks` rebuilds every one from the files it names: ``metrics/evaluate.json``,
``metrics/iterate.json``, ``metrics/sparsification.json`` and ``metrics/mono.json`` (the committed
run), ``metrics/seeds.json`` (``ucfnet seeds --json``: the committed default over its seeds) and
``params.yaml`` (which filter labels each round). ``ucfnet results`` rewrites the blocks;
``ucfnet results --check`` (and the test suite) fails on any block that differs from its files.
"""

from __future__ import annotations

import json
import re
import statistics
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from itertools import pairwise
from pathlib import Path
from typing import Any

import yaml

from ucfnet.errors import InputFileError
from ucfnet.evaluation.campaign_tables import campaign_curve_table, release_table, train_profile_table
from ucfnet.evaluation.markdown import markdown_table
from ucfnet.evaluation.seeds import AUC_SOURCES, default_variant, per_seed, ran_value
from ucfnet.headline import headline_metric
from ucfnet.mono.kinds import MONO_KINDS

#: the documents whose generated blocks ``ucfnet results`` keeps, relative to the project root
DOCUMENTS = ("README.md", "docs/results.md", "weights/README.md", "docs/own-camera.md", "docs/training.md",
             "docs/teacher.md")
#: the committed files the blocks are made from, relative to the project root
SOURCES = {
    "evaluate": "metrics/evaluate.json",
    "iterate": "metrics/iterate.json",
    "sparsification": "metrics/sparsification.json",
    "mono": "metrics/mono.json",
    "seeds": "metrics/seeds.json",
    "camera": "metrics/camera_walkthrough.json",
    "release": "weights/release.json",
    "params": "params.yaml",
}
#: the sources that may be absent (their blocks say so)
OPTIONAL_SOURCES = frozenset({"seeds", "camera", "release"})
#: the card's metrics of the shipped weights: one ``ucfnet evaluate --json`` file a dataset
WEIGHTS_METRICS = "weights/metrics"
#: the pre-training campaign's log (one JSON line a checkpoint) and the training-step profile
CAMPAIGN_LOG = "weights/campaign/log.jsonl"
#: the narrower student's campaign (width 0.125, docs/teacher.md)
STUDENT_CAMPAIGN_LOG = "weights/campaign-w0.125/log.jsonl"
TRAIN_PROFILE = "benchmarks/results/train_profile.json"
#: each round's label sources (the ``label_sources@rK`` stages' ``label_sources.json``), by round folder
LABEL_SOURCES = "metrics/rounds/*/label_sources.json"

_BLOCK = re.compile(r"(<!-- generated:(?P<name>[a-z0-9-]+) by `ucfnet results`: do not edit -->\n)"
                    r"(?P<body>.*?)"
                    r"(<!-- /generated:(?P=name) -->)", re.DOTALL)
#: the human label of each evaluation target
TARGET_LABELS = {
    "synthetic-source": "synthetic source (trained on)",
    "synthetic-target": "synthetic target",
    "middlebury-motorcycle": "motorcycle (real)",
    "synthetic-holdout": "holdout (untuned)",
}
#: the headline metrics' names in a table
METRIC_NAMES = {"d1_all": "D1", "bad1": "bad-1", "bad2": "bad-2", "bad3": "bad-3"}


@dataclass(frozen=True)
class Sources:
    """The committed files the generated tables read, parsed."""

    evaluate: Mapping[str, Any]
    iterate: Mapping[str, Any]
    sparsification: Mapping[str, Any]
    mono: Mapping[str, Any]
    seeds: Mapping[str, Any] | None
    params: Mapping[str, Any]
    weights: Mapping[str, Any] | None
    label_sources: Mapping[str, Any] | None = None
    camera: Mapping[str, Any] | None = None
    release: Mapping[str, Any] | None = None
    campaign: Sequence[Mapping[str, Any]] | None = None
    student_campaign: Sequence[Mapping[str, Any]] | None = None
    train_profile: Mapping[str, Any] | None = None

    @classmethod
    def load(cls, root: Path) -> Sources:
        """Read every source under ``root``; a missing or unreadable one is one error naming it
        (:data:`OPTIONAL_SOURCES` and the weights' metrics may be absent: their blocks say so)."""
        loaded = {key: _read(root / path, optional=key in OPTIONAL_SOURCES) for key, path in SOURCES.items()}
        folder = root / WEIGHTS_METRICS
        loaded["weights"] = {path.stem: _read(path) for path in sorted(folder.glob("*.json"))} or None
        loaded["label_sources"] = {path.parent.name: _read(path) for path in sorted(root.glob(LABEL_SOURCES))} or None
        for key, path in (("campaign", CAMPAIGN_LOG), ("student_campaign", STUDENT_CAMPAIGN_LOG)):
            log = root / path
            loaded[key] = _read_lines(log) if log.exists() else None
        loaded["train_profile"] = _read(root / TRAIN_PROFILE, optional=True)
        return cls(**loaded)


def _read(path: Path, optional: bool = False) -> Any:
    if not path.exists():
        if optional:
            return None
        raise InputFileError(f"{path}: missing; `ucfnet results` builds its tables from it (run `dvc repro`)")
    try:
        text = path.read_text()
        return yaml.safe_load(text) if path.suffix in (".yaml", ".yml") else json.loads(text)
    except (OSError, ValueError, yaml.YAMLError) as error:
        raise InputFileError(f"{path}: not readable as {path.suffix[1:]} ({error})") from error


def _read_lines(path: Path) -> list[Any]:
    try:
        return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
    except (OSError, ValueError) as error:
        raise InputFileError(f"{path}: not readable as JSON lines ({error})") from error


def _pct(value: float | None) -> str:
    return "—" if value is None else f"{value:.2f} %"


def _spread(figures: Mapping[str, Any] | None, name: str, unit: str = " %") -> str:
    entry = (figures or {}).get(name)
    if not entry:
        return "—"
    if entry["n"] < 2:
        return f"{entry['mean']:.2f}{unit} (one seed: no spread)"
    return f"{entry['mean']:.2f} ± {entry['std']:.2f}{unit}"


def _round_label(params: Mapping[str, Any], name: str, final: str) -> str:
    section = params["rounds"][name]
    start = Path(str(section["init_model"])).parent.name
    threshold = section.get("threshold")
    where = "the pre-trained model" if start in ("area_net", "pretrain") else f"round {start[1:]}'s model"
    label = f"after round {name[1:]} (`{section['filter']}` labels at t = {threshold}, trained from {where})"
    return label + (", the final model" if name == final else "")


def _targets(sources: Sources) -> list[str]:
    order = list(sources.params.get("evaluate", {}).get("targets") or [])
    return [t for t in order if t in sources.evaluate] + sorted(set(sources.evaluate) - set(order))


def _default_name(sources: Sources) -> str | None:
    """The seeds' variant that is the committed default: the one that ran params.yaml."""
    if not sources.seeds:
        return None
    variants = sources.seeds.get("variants") or {}
    if len(variants) == 1:
        return next(iter(variants))
    return default_variant(sources.seeds, sources.params)


def _default_variant(sources: Sources) -> Mapping[str, Any] | None:
    name = _default_name(sources)
    return None if name is None else (sources.seeds.get("variants") or {}).get(name)


def default_table(sources: Sources) -> str:
    """Each model of the default on every target: the committed run and mean ± std over the seeds."""
    final = sources.iterate.get("final_round") or list(sources.params["rounds"])[-1]
    figures = _default_variant(sources)
    models = [("pretrained", "pre-trained (the pipeline's start, before any target pixel)")]
    models += [(name, _round_label(sources.params, name, final)) for name in sources.params["rounds"]]
    models += [("sgbm", "OpenCV SGBM + left-right check (holes counted as errors)")]
    targets = _targets(sources)
    header = ["model"]
    for target in targets:
        label = f"{TARGET_LABELS.get(target, target)} {METRIC_NAMES[headline_metric(target)]}"
        header += [f"{label}: committed run", _n_seeds(sources)]
    rows = []
    for model, label in models:
        row = [label]
        for target in targets:
            metric = headline_metric(target)
            row.append(_pct((sources.evaluate[target].get(model) or {}).get(metric)))
            row.append(_spread(figures, f"eval/{target}/{model}/{metric}"))
        rows.append(row)
    return markdown_table(header, rows)


def _n_seeds(sources: Sources) -> str:
    if not sources.seeds:
        return "seeds: none committed"
    default = _default_name(sources)
    found = sorted(e["seed"] for e in sources.seeds.get("experiments") or [] if e.get("variant") == default)
    return f"mean ± std, seeds {', '.join(str(s) for s in found)}"


def auc_table(sources: Sources) -> str:
    """The sparsification AUC of each uncertainty (lower is better) on the pre-trained model."""
    figures = _default_variant(sources)
    rows = []
    for target in _targets(sources):
        committed = sources.sparsification.get(target) or {}
        rows.append([TARGET_LABELS.get(target, target)]
                    + [f"{committed[s]:.2f}" if s in committed else "—" for s in AUC_SOURCES]
                    + [_spread(figures, f"auc/{target}/{s}", unit="") for s in AUC_SOURCES]
                    + [_ordering_holds(sources, target)])
    header = ["target"] + [f"{s}, committed run" for s in AUC_SOURCES] + [f"{s}, {_n_seeds(sources)}"
                                                                       for s in AUC_SOURCES]
    return markdown_table([*header, " < ".join(AUC_SOURCES) + " in"], rows)


def _ordering_holds(sources: Sources, target: str) -> str:
    """In how many of the default's seeds the AUCs keep the order of AUC_SOURCES (the paper's)."""
    default = _default_name(sources)
    if default is None:
        return "—"
    by_source = [per_seed(sources.seeds, default, f"auc/{target}/{s}") for s in AUC_SOURCES]
    seeds = sorted(set.intersection(*(set(values) for values in by_source)), key=str)
    holds = sum(all(a[seed] < b[seed] for a, b in pairwise(by_source)) for seed in seeds)
    return f"{holds} of {len(seeds)} seeds" if seeds else "—"


def label_table(sources: Sources) -> str:
    """Each round's pseudo-labels: density and error against the ground truth kept for measuring."""
    rows = []
    for name, per_target in (sources.iterate.get("rounds") or {}).items():
        section = sources.params["rounds"].get(name, {})
        for target, values in per_target.items():
            rows.append([name, f"`{section.get('filter')}` t = {section.get('threshold')}",
                         TARGET_LABELS.get(target, target), f"{100 * values['label_density']:.1f} %",
                         _pct(values.get("label_d1_all")), f"{values['label_epe']:.2f} px"])
    return markdown_table(["round", "labels", "target", "density", "label D1", "label EPE"], rows)


def _paired(first: Mapping[Any, float], second: Mapping[Any, float]) -> str:
    """first − second over the seeds both have: mean ± sample std (n)."""
    differences = [first[seed] - second[seed] for seed in sorted(set(first) & set(second), key=str)]
    if not differences:
        return "—"
    if len(differences) < 2:
        return f"{differences[0]:+.2f} (one seed: no spread)"
    return f"{statistics.fmean(differences):+.2f} ± {statistics.stdev(differences):.2f} ({len(differences)} seeds)"


def _variant_params(payload: Mapping[str, Any], variant: str | None) -> Mapping[str, Any]:
    return next((e.get("params") or {} for e in payload.get("experiments") or [] if e.get("variant") == variant), {})


#: the round settings a variant is named by where they differ from the default's
_SCHEDULE_KEYS = ("epochs", "lr", "crop", "sampling", "batch_norm", "augment", "trunk", "source_fraction", "l2sp",
                  "ema_agreement_px")


def _schedule_differences(params: Mapping[str, Any], default: Mapping[str, Any], rounds: list[str]) -> list[str]:
    """Each round's settings that differ from ``default``'s, e.g. ``r1 lr 0.0005, batch_norm train``."""
    named = []
    for name in rounds:
        ran = {key: ran_value(params, f"rounds.{name}.{key}") for key in _SCHEDULE_KEYS}
        changed = [f"{key} {value}" for key, value in ran.items()
                   if value != ran_value(default, f"rounds.{name}.{key}")]
        if changed:
            named.append(f"{name} {', '.join(changed)}")
    return named


def variant_name(payload: Mapping[str, Any], variant: str, default_start: str | None = None,
                 default: Mapping[str, Any] | None = None) -> str:
    """What a variant of a seeds file does to the rounds, said from its params: each round's label
    filter and threshold, where round 2 starts, whether the area net is adapted, the round settings
    it does not share with ``default`` (the default's flat params, when given), and the weights it
    starts from where they are not ``default_start`` (the default's ``pretrain.init_checkpoint``)."""
    params = _variant_params(payload, variant)
    start = params.get("pretrain.init_checkpoint")
    origin = [] if default_start is None or start == default_start else [f"from `{start}`, not the default's start"]
    rounds = sorted({key.split(".")[1] for key in params if key.startswith("rounds.")})
    if not rounds:
        return ", ".join([f"`{variant}`", *origin])

    def of(name: str, key: str) -> Any:
        return params.get(f"rounds.{name}.{key}")

    def rule(name: str) -> str:
        threshold, density = of(name, "threshold"), of(name, "density")
        cut = "" if threshold is None else f" t = {threshold}"
        return f"{name} `{of(name, 'filter')}`" + (cut if density is None else f" at density {density}")

    parts = [rule(name) for name in rounds]
    later = [name for name in rounds[1:] if of(name, "init_model") == of(rounds[0], "init_model")]
    if later:
        parts.append(f"{', '.join(later)} from the pre-trained model")
    adapted = [f"{name} {of(name, 'area_epochs')}" for name in rounds if of(name, "area_epochs")]
    if adapted:
        parts.append(f"area net adapted ({', '.join(adapted)} epochs)")
    parts += _schedule_differences(params, default or params, rounds)
    return ", ".join(parts + origin)


def comparison_table(sources: Sources) -> str:
    """The default's final model against every other committed variant's, paired per seed, and the
    monocular network on the final labels against the one on ground truth."""
    default = _default_name(sources)
    variants = list((sources.seeds or {}).get("variants") or {})
    if default is None:
        return "No seeds of the default committed: nothing to compare."
    final = sources.iterate.get("final_round") or list(sources.params["rounds"])[-1]
    default_params = _variant_params(sources.seeds, default)
    start = default_params.get("pretrain.init_checkpoint")
    rows = []
    for other in (v for v in variants if v != default):
        for target in _targets(sources):
            metric = headline_metric(target)
            figure = f"eval/{target}/{final}/{metric}"
            mine, theirs = per_seed(sources.seeds, default, figure), per_seed(sources.seeds, other, figure)
            rows.append([f"final model, {TARGET_LABELS.get(target, target)} {METRIC_NAMES[metric]}",
                         variant_name(sources.seeds, other, start, default_params),
                         _spread(_default_variant(sources), figure), _spread(sources.seeds["variants"][other], figure),
                         _paired(mine, theirs)])
    mono = [per_seed(sources.seeds, default, f"mono/{kind}/abs_rel") for kind in ("pseudo_label", "ground_truth")]
    if all(mono):
        figures = _default_variant(sources)
        rows.append(["mono AbsRel, `pseudo_label` against `ground_truth`", "the default itself",
                     _spread(figures, "mono/pseudo_label/abs_rel", unit=""),
                     _spread(figures, "mono/ground_truth/abs_rel", unit=""), _paired(*mono)])
    header = ["figure", "compared with", "default", "compared", "default − compared, paired per seed"]
    return markdown_table(header, rows)


def label_sources_table(sources: Sources) -> str:
    """Each round's label sources at equal density (the ``label_sources@rK`` stages' ``label_sources.json``)."""
    if not sources.label_sources:
        return "No `metrics/rounds/*/label_sources.json` committed."

    def cell(figures: Mapping[str, Any] | None) -> str:
        if not figures:
            return "—"
        return f"{_pct(figures.get('label_d1_all'))} at {100 * figures['density']:.1f} %"

    rows = []
    for name, per_target in sources.label_sources.items():
        section = sources.params["rounds"].get(name, {})
        for target, figures in per_target.items():
            own, at_sgbm, at_filter = (figures["own_cut"], figures["at_sgbm_density"],
                                       figures["at_round_filter_density"])
            rows.append([name, TARGET_LABELS.get(target, target), cell(own.get("sgbm")),
                         cell(at_sgbm.get("u_area")), cell(at_sgbm.get("u_pixel")),
                         f"`{section.get('filter')}` t = {section.get('threshold')}: {cell(own.get('round_filter'))}",
                         cell(own.get("network_on_round_filter")), cell(own.get("network_off_round_filter")),
                         cell(at_filter.get("sgbm")), cell(at_filter.get("u_area"))])
    return markdown_table(["round", "target", "SGBM (LRC ≤ 1 px)", "U_area at SGBM's density",
                   "U_pixel at SGBM's density", "the round's filter", "the network on the filter's pixels",
                   "the network off the filter's pixels", "SGBM at the filter's density",
                   "U_area at the filter's density"], rows)


def mono_table(sources: Sources) -> str:
    """The monocular networks of the committed run and over the seeds (AbsRel, RMSE)."""
    figures = _default_variant(sources)
    rows = []
    for kind in MONO_KINDS:
        values = sources.mono.get(kind)
        if not isinstance(values, Mapping):
            continue
        rows.append([f"`{kind}`", f"{values['abs_rel']:.3f}", f"{values['rmse']:.3f}",
                     _spread(figures, f"mono/{kind}/abs_rel", unit=""), _spread(figures, f"mono/{kind}/rmse", unit="")])
    seeds = _n_seeds(sources)
    return markdown_table(["mono trained on", "AbsRel, committed run", "RMSE (m), committed run", f"AbsRel, {seeds}",
                   f"RMSE (m), {seeds}"], rows)


def _label_order(dataset: str) -> tuple[int, str]:
    order = list(TARGET_LABELS)
    return (order.index(dataset) if dataset in order else len(order), dataset)


def weights_table(sources: Sources) -> str:
    """The shipped pre-trained weights on every dataset of ``weights/metrics/`` (``ucfnet evaluate --json``)."""
    if not sources.weights:
        return f"No `{WEIGHTS_METRICS}/*.json` committed."
    rows = [[TARGET_LABELS.get(dataset, dataset), str(values["n_pairs"]), _pct(values["d1_all"]),
             _pct(values["bad2"]), _pct(values["bad1"]), f"{values['epe']:.2f} px"]
            for dataset, values in sorted(sources.weights.items(), key=lambda item: _label_order(item[0]))]
    return markdown_table(["dataset", "pairs", "D1", "bad-2", "bad-1", "EPE"], rows)


def _scores(values: Mapping[str, Any]) -> str:
    return f"D1 {_pct(values['d1_all'])}, bad-2 {_pct(values['bad2'])}, EPE {values['epe']:.2f} px"


def camera_table(sources: Sources) -> str:
    """docs/own-camera.md's walkthrough as measured (``scripts/camera_walkthrough.py``'s JSON)."""
    walk = sources.camera
    if not walk:
        return "No `metrics/camera_walkthrough.json` committed."
    camera, scale = walk["camera"], walk["scale"]
    low, high = camera["ground_truth_px"]
    rows = [[f"`ucfnet infer --dataset {entry['spec']}` (scale 1)",
             f"refused in {entry['lines']} line: range about {entry['estimated_px']:g} px, suggested scale "
             f"{entry['suggested_scale']:g}; nothing written" if entry["wrote_nothing"] else "refused, but wrote files"]
            for entry in walk["refused"].values()]
    def sizes(entry: Mapping[str, Any]) -> str:
        return " and ".join("×".join(map(str, shape)) for shape in entry["map_shapes"])

    def written(entry: Mapping[str, Any]) -> str:
        return (f"{entry['pairs_written']} pairs, {', '.join(entry['maps'])} of {sizes(entry)}, "
                f"{entry['pairs_per_second']:.2f} pairs/s")

    rows += [[f"`ucfnet infer --dataset {entry['spec']}`", written(entry)]
             for entry in walk["pretrained_maps"].values()]
    rows.append([f"`ucfnet evaluate` (shipped weights, scale {scale:g})", _scores(walk["pretrained_scores"])])
    done = walk.get("round")
    if done:
        refused = re.search(r"reach (?:at least )?about (?P<px>[0-9]+) px.*?Give it a scale that fits: (?P<fit>\S+)",
                            done["refused_at_scale_1"])
        rows.append(["`dvc repro predict@r1`, target `pairs:data/ingested` (scale 1)",
                     f"refused: range about {refused['px']} px, suggested `{refused['fit']}`" if refused
                     else done["refused_at_scale_1"]])
        rows.append([f"`dvc repro adapt@r1`, target `{done['target']}`",
                     f"ran {', '.join(done['stages_ran'])} in {done['adapt_seconds'] / 60:.1f} min"])
        adapted = done["adapted_maps"]
        rows.append([f"`ucfnet infer --dataset {adapted['spec']}` (round 1's model)", written(adapted)])
        rows.append([f"`ucfnet evaluate` (round 1's model, scale {scale:g})", _scores(done["adapted_scores"])])
    header = (f"{camera['pairs']} generated pairs of {camera['rows']}×{camera['columns']}, ground-truth disparities "
              f"{low:g}–{high:g} px, as `middlebury:DIR/mb` and `pairs:DIR/cam`; `{walk['command']}`, "
              f"{walk['threads']} CPU thread(s).\n\n")
    return header + markdown_table(["step", "result"], rows)


#: every generated block by name
BLOCKS: dict[str, Callable[[Sources], str]] = {
    "default-results": default_table,
    "default-aucs": auc_table,
    "default-labels": label_table,
    "default-mono": mono_table,
    "default-comparison": comparison_table,
    "default-label-sources": label_sources_table,
    "weights-metrics": weights_table,
    "camera-walkthrough": camera_table,
    "campaign-curve": lambda sources: campaign_curve_table(sources.campaign, CAMPAIGN_LOG),
    "student-campaign-curve": lambda sources: campaign_curve_table(sources.student_campaign, STUDENT_CAMPAIGN_LOG),
    "release": lambda sources: release_table(sources.release),
    "train-profile": lambda sources: train_profile_table(sources.train_profile),
}


def render_document(text: str, sources: Sources, document: str = "document") -> str:
    """``text`` with every generated block rebuilt from ``sources``; an unknown block name is an error."""
    def rebuild(match: re.Match[str]) -> str:
        name = match.group("name")
        if name not in BLOCKS:
            raise InputFileError(f"{document}: unknown generated block {name!r}; known: {', '.join(BLOCKS)}")
        return f"{match.group(1)}{BLOCKS[name](sources)}\n{match.group(4)}"

    return _BLOCK.sub(rebuild, text)


def block_names(text: str) -> list[str]:
    """The names of the generated blocks in ``text``, in order."""
    return [m.group("name") for m in _BLOCK.finditer(text)]


def stale_documents(root: Path, write: bool = False) -> list[str]:
    """The documents (of :data:`DOCUMENTS` under ``root``) whose generated blocks differ from the
    committed files; with ``write`` they are rewritten (atomically) and still listed."""
    from ucfnet.io.atomic import atomic_write_text

    sources = Sources.load(root)
    stale = []
    for document in DOCUMENTS:
        path = root / document
        if not path.exists():
            continue
        text = path.read_text()
        fresh = render_document(text, sources, document)
        if fresh != text:
            stale.append(document)
            if write:
                atomic_write_text(path, fresh)
    return stale
