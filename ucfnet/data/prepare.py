"""The prepare step: write every built-in dataset and its manifest under ``data_root``.

Outputs (each folder and file replaced atomically, so a killed prepare leaves the previous
version or nothing, never a half-written one)::

    data_root/synthetic/source/<scene>/…      synthetic-source (Middlebury layout)
    data_root/synthetic/target/<scene>/…      synthetic-target
    data_root/middlebury-motorcycle/motorcycle/…
    data_root/manifests/<name>.parquet        one manifest a dataset
"""

from __future__ import annotations

import os
from pathlib import Path

from ucfnet.data.manifest import write_manifest
from ucfnet.data.motorcycle import prepare_motorcycle
from ucfnet.data.specs import builtin_dir, manifest_path, scan_builtin_folder
from ucfnet.data.synthetic import DEFAULT_SOURCE, DEFAULT_TARGET, SyntheticSpec, generate_from_spec


def prepare_builtin_datasets(
    data_root: str | os.PathLike[str], source: SyntheticSpec = DEFAULT_SOURCE,
    target: SyntheticSpec = DEFAULT_TARGET,
) -> dict[str, Path]:
    """Generate the synthetic source/target domains and the Motorcycle pair, then their manifests.

    Returns ``{dataset name: manifest path}``.
    """
    data_root = Path(data_root)
    generate_from_spec(builtin_dir("synthetic-source", data_root), "source", source)
    generate_from_spec(builtin_dir("synthetic-target", data_root), "target", target)
    prepare_motorcycle(builtin_dir("middlebury-motorcycle", data_root))
    # Manifests come last and from the final folders, so they point at real paths; each is
    # written atomically on its own, leaving other datasets' manifests in the folder alone.
    return {
        name: write_manifest(scan_builtin_folder(name, data_root), manifest_path(name, data_root))
        for name in ("synthetic-source", "synthetic-target", "middlebury-motorcycle")
    }
