"""The engines of the ``prepare``, ``source_manifests`` and ``target_manifests`` stages (the stages only call them).

``prepare_builtin_datasets`` writes every built-in dataset; ``write_manifests`` resolves every
dataset spec named in params into a Parquet manifest. Each folder and file is replaced atomically,
so a killed run leaves the previous version or nothing, never a half-written one::

    data_root/synthetic/source/<scene>/…      synthetic-source (Middlebury layout)
    data_root/synthetic/target/<scene>/…      synthetic-target
    data_root/synthetic/holdout/<scene>/…     synthetic-holdout (when prepare.holdout is set)
    data_root/middlebury-motorcycle/motorcycle/…
    data_root/manifests/source/<name>.parquet   one manifest a dataset spec pre-training reads
    data_root/manifests/targets/<name>.parquet  one a target, evaluation or mono dataset spec
"""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Callable, Sequence
from pathlib import Path

from ucfnet.config import Params, PrepareParams
from ucfnet.data.manifest import write_manifest
from ucfnet.data.motorcycle import prepare_motorcycle
from ucfnet.data.pairs import StereoPair
from ucfnet.data.rescale import check_scale_fits
from ucfnet.data.specs import (
    builtin_dir,
    manifest_path,
    rejected_path,
    resolve_dataset,
    spec_name,
    with_scale,
)
from ucfnet.data.synthetic import SyntheticSpec, generate_from_spec
from ucfnet.errors import DatasetError
from ucfnet.spec_options import split_options

log = logging.getLogger("ucfnet.data.prepare")


def prepare_builtin_datasets(prepare: PrepareParams, data_root: Path) -> None:
    """Generate the synthetic domains and write the real Middlebury motorcycle pair."""
    for name, kind, domain in (("synthetic-source", "source", prepare.source),
                               ("synthetic-target", "target", prepare.target),
                               ("synthetic-holdout", "holdout", prepare.holdout)):
        if domain is None:
            continue
        scenes = generate_from_spec(builtin_dir(name, data_root), kind, SyntheticSpec.from_params(domain))
        log.info("%s: %d pairs of %dx%d", name, len(scenes), domain.height, domain.width)
    prepare_motorcycle(builtin_dir("middlebury-motorcycle", data_root))


def held_out_split(pairs: list[StereoPair], n_test: int) -> list[StereoPair]:
    """Mark the last ``n_test`` pairs ``split="test"`` (at least one pair stays for training)."""
    n_test = min(n_test, len(pairs) - 1)
    return [dataclasses.replace(pair, split="test" if index >= len(pairs) - n_test else "train")
            for index, pair in enumerate(pairs)]


def manifest_specs(params: Params, group: str) -> list[str]:
    """Every dataset spec of a manifest group (``source``: pretrain and area net; ``targets``: the
    targets, evaluation and mono datasets), each once, in the order params names them, without
    their ``?`` options: a manifest lists a dataset's files, whatever scale a stage sees them at."""
    if group == "source":
        specs = [params.pretrain.dataset, params.area_net.dataset]
    else:
        specs = [*params.targets, *params.evaluate.targets, params.mono.dataset]
    specs = list(dict.fromkeys(split_options(spec)[0] for spec in specs))
    names: dict[str, str] = {}
    for spec in specs:
        name = spec_name(spec)
        if name in names:
            raise DatasetError(
                f"dataset specs {names[name]!r} and {spec!r} would share the manifest name {name!r}"
                " (folders of the same name); rename or move one of the folders"
            )
        names[name] = spec
    return specs


#: how ``?scale=auto`` is resolved: (spec, its pairs at scale 1) → the scale
AutoScale = Callable[[str, Sequence[StereoPair]], float]


def write_manifests(params: Params, data_root: Path, group: str,
                    auto_scale: AutoScale | None = None) -> dict[str, Path]:
    """One manifest a dataset spec of the group; the mono dataset's last ``mono.test_pairs`` are
    held out (in the ``targets`` group, which holds the mono dataset).

    In the ``targets`` group, a ``pairs:`` adaptation target may hold no pairs yet (a drop folder
    such as ``data/ingested``), and a target that says ``?scale=auto`` gets its scale from
    ``auto_scale``, once, kept in its manifest for every stage that reads it.

    Returns ``{spec without options: manifest path}``.
    """
    targets = [split_options(spec) for spec in params.targets] if group == "targets" else []
    auto = {base for base, options in targets if options.scale is None}
    written = {}
    for spec in manifest_specs(params, group):
        name = spec_name(spec)
        pairs = resolve_dataset(spec, data_root, rejected_table=rejected_path(name, data_root, group),
                                allow_empty=any(spec == base for base, _ in targets))
        if group == "targets" and spec == split_options(params.mono.dataset)[0] and params.mono.test_pairs:
            # held out from monocular training, for its evaluation
            pairs = held_out_split(pairs, params.mono.test_pairs)
        chosen = None
        if spec in auto and pairs:
            if auto_scale is None:
                raise ValueError(f"{spec}: a target with scale=auto needs an auto_scale resolver")
            chosen = auto_scale(spec, pairs)
            check_scale_fits(with_scale(pairs, chosen), f"{spec}?scale=auto (chose {chosen:g})")
        written[spec] = write_manifest(pairs, manifest_path(name, data_root, group), auto_scale=chosen)
        log.info("%s: %d pairs → %s", spec, len(pairs), written[spec])
    return written
