"""DVC stage `prepare`: the synthetic source and target domains and the real Middlebury motorcycle pair."""

from __future__ import annotations

import logging

from ucfnet.config import SyntheticDomainParams
from ucfnet.data.motorcycle import prepare_motorcycle
from ucfnet.data.specs import builtin_dir
from ucfnet.data.synthetic import SyntheticSpec, generate_from_spec
from ucfnet.runtime import DATA_ROOT, run_stage, start_stage

log = logging.getLogger("ucfnet.stages.prepare")


def _spec(domain: SyntheticDomainParams) -> SyntheticSpec:
    return SyntheticSpec(
        n_pairs=domain.n_pairs, height=domain.height, width=domain.width,
        min_disparity=domain.min_disparity, max_disparity=domain.max_disparity,
        seed=domain.seed, grayscale=domain.grayscale,
    )


def main() -> None:
    ctx = start_stage("prepare")
    prepare = ctx.params.prepare
    for name, kind, domain in (("synthetic-source", "source", prepare.source),
                               ("synthetic-target", "target", prepare.target)):
        scenes = generate_from_spec(builtin_dir(name, DATA_ROOT), kind, _spec(domain))
        log.info("%s: %d pairs of %dx%d", name, len(scenes), domain.height, domain.width)
    prepare_motorcycle(builtin_dir("middlebury-motorcycle", DATA_ROOT))


if __name__ == "__main__":
    run_stage(main)
