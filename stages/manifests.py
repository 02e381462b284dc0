"""DVC stages `source_manifests` and `target_manifests`: one Parquet manifest per dataset spec of a group.

    python -m stages.manifests --group source    # pretrain.dataset, area_net.dataset
    python -m stages.manifests --group targets   # targets, evaluate.targets, mono.dataset
"""

from __future__ import annotations

import argparse
import functools

from ucfnet.data.prepare import write_manifests
from ucfnet.data.specs import MANIFEST_GROUPS
from ucfnet.data.target_checks import auto_scale
from ucfnet.runtime.paths import DATA_ROOT
from ucfnet.runtime.stage import run_stage, start_stage


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--group", required=True, choices=MANIFEST_GROUPS)
    group = parser.parse_args().group
    ctx = start_stage(f"{'source' if group == 'source' else 'target'}_manifests")
    # a target's ?scale=auto is chosen here, once, for the network's max_disp, and kept in its manifest
    write_manifests(ctx.params, DATA_ROOT, group,
                    auto_scale=functools.partial(auto_scale, max_disp=float(ctx.params.model.max_disp)))


if __name__ == "__main__":
    run_stage(main)
