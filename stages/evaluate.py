"""DVC stage `evaluate`: every model on every labelled target — tables, sparsification curves, figures, report."""

from __future__ import annotations

import shutil
from pathlib import Path

from ucfnet.data.specs import spec_name
from ucfnet.evaluation.engine import run_evaluation
from ucfnet.evaluation.inputs import EvaluationInputs, RoundInputs, SparsificationSettings
from ucfnet.io.atomic import atomic_copy, atomic_directory
from ucfnet.runtime.paths import AREA_MODEL, DATA_ROOT, METRICS, RUNS, round_dir
from ucfnet.runtime.precision import set_precision
from ucfnet.runtime.stage import run_stage, start_stage

REPORT_DIR = Path("docs") / "report"
PLOTS_DIR = Path("plots")


def _copy_tree(source: Path, target: Path) -> None:
    with atomic_directory(target) as tmp:
        shutil.copytree(source, tmp, dirs_exist_ok=True)


def main() -> None:
    ctx = start_stage("evaluate")
    params = ctx.params
    set_precision(params.inference.precision)
    models = {"pretrained": AREA_MODEL}
    models.update({name: round_dir(name) / "model.pt" for name in params.round_names})
    inputs = EvaluationInputs(
        models=models,
        targets=[(spec_name(spec), spec) for spec in params.evaluate.targets],
        data_root=DATA_ROOT,
        device=params.common.device,
        rounds=[RoundInputs(name, round_dir(name) / "labels", round_dir(name) / "predictions",
                            METRICS / "rounds" / name / "label_sources.json",
                            METRICS / "rounds" / name / "predict.json")
                for name in params.round_names],
        mono_metrics_path=METRICS / "mono.json",
        exclude_beyond_max_disp=params.evaluate.exclude_beyond_max_disp,
        sparsification=SparsificationSettings(
            step=params.evaluate.sparsification_step,
            sgbm_num_disparities=params.sgbm.num_disparities,
            sgbm_block_size=params.sgbm.block_size,
        ),
    )
    out_dir = RUNS / "evaluate"
    run_evaluation(inputs, out_dir)
    # The small, diffable and committable parts go where DVC and Git readers look for them.
    atomic_copy(out_dir / "metrics.json", METRICS / "evaluate.json")
    atomic_copy(out_dir / "sparsification.json", METRICS / "sparsification.json")
    _copy_tree(out_dir / "plots", PLOTS_DIR)
    _copy_tree(out_dir / "report", REPORT_DIR)


if __name__ == "__main__":
    run_stage(main)
