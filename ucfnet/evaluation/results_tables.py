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
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from ucfnet.errors import InputFileError
from ucfnet.evaluation.seeds import AUC_SOURCES
from ucfnet.headline import headline_metric
from ucfnet.mono.kinds import MONO_KINDS

#: the documents whose generated blocks ``ucfnet results`` keeps, relative to the project root
DOCUMENTS = ("README.md", "docs/results.md", "weights/README.md")
#: the committed files the blocks are made from, relative to the project root
SOURCES = {
    "evaluate": "metrics/evaluate.json",
    "iterate": "metrics/iterate.json",
    "sparsification": "metrics/sparsification.json",
    "mono": "metrics/mono.json",
    "seeds": "metrics/seeds.json",
    "params": "params.yaml",
}
#: the card's metrics of the shipped weights: one ``ucfnet evaluate --json`` file a dataset
WEIGHTS_METRICS = "weights/metrics"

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

    @classmethod
    def load(cls, root: Path) -> Sources:
        """Read every source under ``root``; a missing or unreadable one is one error naming it
        (``metrics/seeds.json`` and the weights' metrics may be absent: their blocks say so)."""
        loaded = {key: _read(root / path, optional=key == "seeds") for key, path in SOURCES.items()}
        folder = root / WEIGHTS_METRICS
        loaded["weights"] = {path.stem: _read(path) for path in sorted(folder.glob("*.json"))} or None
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


def _table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return "\n".join(lines)


def _default_variant(seeds: Mapping[str, Any] | None) -> Mapping[str, Any] | None:
    if not seeds:
        return None
    variants = seeds.get("variants") or {}
    return variants.get("default") or (next(iter(variants.values())) if len(variants) == 1 else None)


def default_table(sources: Sources) -> str:
    """Each model of the default on every target: the committed run and mean ± std over the seeds."""
    final = sources.iterate.get("final_round") or list(sources.params["rounds"])[-1]
    figures = _default_variant(sources.seeds)
    models = [("pretrained", "pre-trained (the pipeline's start, before any target pixel)")]
    models += [(name, _round_label(sources.params, name, final)) for name in sources.params["rounds"]]
    models += [("sgbm", "OpenCV SGBM + left-right check (holes counted as errors)")]
    targets = _targets(sources)
    header = ["model"]
    for target in targets:
        label = f"{TARGET_LABELS.get(target, target)} {METRIC_NAMES[headline_metric(target)]}"
        header += [f"{label}: committed run", _n_seeds(sources.seeds)]
    rows = []
    for model, label in models:
        row = [label]
        for target in targets:
            metric = headline_metric(target)
            row.append(_pct((sources.evaluate[target].get(model) or {}).get(metric)))
            row.append(_spread(figures, f"eval/{target}/{model}/{metric}"))
        rows.append(row)
    return _table(header, rows)


def _n_seeds(seeds: Mapping[str, Any] | None) -> str:
    if not seeds:
        return "seeds: none committed"
    found = sorted(e["seed"] for e in seeds.get("experiments") or [])
    return f"mean ± std, seeds {', '.join(str(s) for s in found)}"


def auc_table(sources: Sources) -> str:
    """The sparsification AUC of each uncertainty (lower is better) on the pre-trained model."""
    figures = _default_variant(sources.seeds)
    rows = []
    for target in _targets(sources):
        committed = sources.sparsification.get(target) or {}
        rows.append([TARGET_LABELS.get(target, target)]
                    + [f"{committed[s]:.2f}" if s in committed else "—" for s in AUC_SOURCES]
                    + [_spread(figures, f"auc/{target}/{s}", unit="") for s in AUC_SOURCES])
    header = ["target"] + [f"{s}, committed run" for s in AUC_SOURCES] + [f"{s}, {_n_seeds(sources.seeds)}"
                                                                       for s in AUC_SOURCES]
    return _table(header, rows)


def label_table(sources: Sources) -> str:
    """Each round's pseudo-labels: density and error against the ground truth kept for measuring."""
    rows = []
    for name, per_target in (sources.iterate.get("rounds") or {}).items():
        section = sources.params["rounds"].get(name, {})
        for target, values in per_target.items():
            rows.append([name, f"`{section.get('filter')}` t = {section.get('threshold')}",
                         TARGET_LABELS.get(target, target), f"{100 * values['label_density']:.1f} %",
                         _pct(values.get("label_d1_all")), f"{values['label_epe']:.2f} px"])
    return _table(["round", "labels", "target", "density", "label D1", "label EPE"], rows)


def mono_table(sources: Sources) -> str:
    """The monocular networks of the committed run and over the seeds (AbsRel, RMSE)."""
    figures = _default_variant(sources.seeds)
    rows = []
    for kind in MONO_KINDS:
        values = sources.mono.get(kind)
        if not isinstance(values, Mapping):
            continue
        rows.append([f"`{kind}`", f"{values['abs_rel']:.3f}", f"{values['rmse']:.3f}",
                     _spread(figures, f"mono/{kind}/abs_rel", unit=""), _spread(figures, f"mono/{kind}/rmse", unit="")])
    seeds = _n_seeds(sources.seeds)
    return _table(["mono trained on", "AbsRel, committed run", "RMSE (m), committed run", f"AbsRel, {seeds}",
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
    return _table(["dataset", "pairs", "D1", "bad-2", "bad-1", "EPE"], rows)


#: every generated block by name
BLOCKS: dict[str, Callable[[Sources], str]] = {
    "default-results": default_table,
    "default-aucs": auc_table,
    "default-labels": label_table,
    "default-mono": mono_table,
    "weights-metrics": weights_table,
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
