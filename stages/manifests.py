"""DVC stage `manifests`: one Parquet manifest per dataset spec named in params."""

from __future__ import annotations

import dataclasses
import logging

from ucfnet.data.manifest import write_manifest
from ucfnet.data.specs import manifest_path, rejected_path, resolve_dataset, spec_name
from ucfnet.runtime import DATA_ROOT, run_stage, start_stage

log = logging.getLogger("ucfnet.stages.manifests")

HELD_OUT_DATASET = "synthetic-target"


def main() -> None:
    ctx = start_stage("manifests")
    params = ctx.params
    specs = dict.fromkeys([params.pretrain.dataset, params.area_net.dataset, *params.targets, *params.evaluate.targets])
    for spec in specs:
        name = spec_name(spec)
        pairs = resolve_dataset(spec, DATA_ROOT, rejected_table=rejected_path(name, DATA_ROOT))
        if spec == HELD_OUT_DATASET and params.prepare.target_test_pairs:
            # The last pairs of the synthetic target are held out from monocular training.
            n_test = min(params.prepare.target_test_pairs, len(pairs) - 1)
            pairs = [
                dataclasses.replace(pair, split="test" if index >= len(pairs) - n_test else "train")
                for index, pair in enumerate(pairs)
            ]
        path = write_manifest(pairs, manifest_path(name, DATA_ROOT))
        log.info("%s: %d pairs → %s", spec, len(pairs), path)


if __name__ == "__main__":
    run_stage(main)
