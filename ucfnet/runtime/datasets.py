"""The pairs a stage works on, read through the manifests the two manifests stages wrote."""

from __future__ import annotations

from pathlib import Path

from ucfnet.config import Params
from ucfnet.data.manifest import read_auto_scale, read_manifest
from ucfnet.data.pairs import StereoPair
from ucfnet.data.rescale import check_scale_fits
from ucfnet.data.specs import manifest_path, spec_name, with_scale
from ucfnet.errors import DatasetError
from ucfnet.runtime.paths import DATA_ROOT
from ucfnet.spec_options import split_options


def dataset_pairs(spec: str, group: str = "targets", data_root: Path = DATA_ROOT) -> list[StereoPair]:
    """The pairs of a dataset spec, read through the manifest its group's stage wrote
    (``source_manifests`` or ``target_manifests``), carrying the spec's scale: for ``?scale=auto``
    the one target_manifests chose and kept in the manifest. A scale at which an image falls below
    the network's smallest input is one :class:`DatasetError` (the command line's rule)."""
    path = manifest_path(spec_name(spec), data_root, group)
    stage = "source_manifests" if group == "source" else "target_manifests"
    if not path.is_file():
        raise DatasetError(f"dataset {spec!r} has no manifest at {path}; run `dvc repro {stage}` first")
    pairs, scale = read_manifest(path), split_options(spec)[1].scale
    if scale is None:
        scale = read_auto_scale(path)
        if scale is None and pairs:
            raise DatasetError(f"dataset {spec!r}: its manifest {path} has no scale chosen for scale=auto;"
                               f" run `dvc repro {stage}` first")
    pairs = with_scale(pairs, scale or 1.0)
    check_scale_fits(pairs, spec)
    return pairs


def target_pairs_by_spec(params: Params, data_root: Path = DATA_ROOT) -> dict[str, list[StereoPair]]:
    """The pairs of every adaptation target spec (``targets`` in params), in their order."""
    return {spec: dataset_pairs(spec, "targets", data_root) for spec in params.targets}


def target_pairs(params: Params, data_root: Path = DATA_ROOT) -> list[StereoPair]:
    """Every adaptation target pair (``targets`` in params), each pair once."""
    pairs: dict[str, StereoPair] = {}
    for spec_pairs in target_pairs_by_spec(params, data_root).values():
        for pair in spec_pairs:
            pairs.setdefault(pair.pair_id, pair)
    return list(pairs.values())
