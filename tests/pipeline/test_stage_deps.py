"""Every DVC stage's deps cover every project file its command imports, so `dvc repro` re-runs it
when any of them changes (the import closure is static: see ``import_closure.py`` beside this file)."""

from __future__ import annotations

import dataclasses
import subprocess
import sys
from pathlib import Path

import pytest
from import_closure import import_closure, minimal_cover, stages_of

ROOT = Path(__file__).resolve().parents[2]
STAGES = stages_of(ROOT / "dvc.yaml")


def test_every_stage_of_dvc_yaml_is_checked() -> None:
    assert {stage.name for stage in STAGES} == {
        "validate", "prepare", "source_manifests", "target_manifests",
        "pretrain", "area_net", "predict", "filter", "label_sources", "adapt", "iterate", "mono_train",
        "evaluate",
    }


@pytest.mark.parametrize("stage", STAGES, ids=[stage.name for stage in STAGES])
def test_stage_deps_cover_its_import_closure(stage) -> None:
    missing = stage.uncovered()
    assert not missing, (
        f"dvc.yaml stage {stage.name!r} imports files its deps do not cover: {[str(p) for p in missing]}."
        " `python tests/pipeline/import_closure.py` prints the deps each stage needs."
    )


def test_a_removed_dep_is_reported() -> None:
    pretrain = next(stage for stage in STAGES if stage.name == "pretrain")
    without_models = dataclasses.replace(pretrain, deps=tuple(d for d in pretrain.deps if d != "ucfnet/models"))
    missing = {str(path) for path in without_models.uncovered()}
    assert "ucfnet/models/stereo/uncertainty.py" in missing  # the paper's U, reached through the network
    assert "ucfnet/models/ops/conv3d.py" in missing


def test_closure_follows_lazy_relative_and_function_level_imports(tmp_path: Path) -> None:
    files = {
        "ucfnet/__init__.py": "",
        "ucfnet/models/__init__.py": '_LAZY_EXPORTS = {"Net": "ucfnet.models.net"}\n',
        "ucfnet/models/net.py": "from .blocks import block\n",
        "ucfnet/models/blocks.py": "def block():\n    from ucfnet.ops import kernel\n",
        "ucfnet/ops.py": "kernel = 1\n",
        "ucfnet/unused.py": "",
        "stages/__init__.py": "",
        "stages/train.py": "import numpy\nfrom ucfnet.models import Net\n",
    }
    for name, text in files.items():
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_text(text)
    closure = {str(path) for path in import_closure(tmp_path, "stages.train")}
    assert closure == set(files) - {"ucfnet/unused.py"}
    assert minimal_cover(tmp_path, map(Path, closure - {"ucfnet/ops.py"}))[:2] == ["stages", "ucfnet/__init__.py"]


def test_runtime_imports_no_network_loss_or_dataset() -> None:
    code = "import sys, ucfnet.runtime.stage; print(' '.join(sorted(m for m in sys.modules if m.startswith('ucfnet'))))"
    loaded = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True,
                            check=True).stdout.split()
    assert "ucfnet.runtime.stage" in loaded and "ucfnet.config" in loaded
    switch = {"ucfnet.models", "ucfnet.models.ops", "ucfnet.models.ops.switch"}  # the kernel switch alone (light)
    heavy = [m for m in loaded if m.startswith(("ucfnet.models", "ucfnet.training", "ucfnet.losses", "ucfnet.data"))
             and m not in switch]
    assert not heavy, f"ucfnet.runtime.stage pulls in {heavy}"
    assert len(loaded) <= 17  # 17: ucfnet.spec_options, which params validation checks the specs with (stdlib only)


def test_training_curves_are_persistent_outputs() -> None:
    """DVC deletes a non-persistent output before re-running its stage: a resumed run would lose the
    curve up to its checkpoint (the engine keeps it, `tests/training`), so every live/ out persists.
    And it is cached: under the git-ignored runs/ a `cache: false` out can never be restored, so
    every experiment and fresh checkout would see its stage as changed."""
    import yaml

    spec = yaml.safe_load((ROOT / "dvc.yaml").read_text(encoding="utf-8"))
    live = {}
    for name, stage in spec["stages"].items():
        for out in stage.get("do", stage).get("outs", []):
            if isinstance(out, dict) and next(iter(out)).endswith("/live"):
                live[name] = next(iter(out.values()))
    assert set(live) == {"pretrain", "area_net", "adapt"}
    assert all(options == {"persist": True} for options in live.values()), live


def test_metrics_and_the_params_check_survive_a_failed_run() -> None:
    """DVC deletes a stage's non-persistent outputs and metrics before running it, so a stage that
    then fails (a full disk, a typo caught by validate) used to leave none: every metrics file and
    validate's output persist, and their writers replace them atomically when the stage succeeds."""
    import yaml

    spec = yaml.safe_load((ROOT / "dvc.yaml").read_text(encoding="utf-8"))
    for name, stage in spec["stages"].items():
        for entry in stage.get("do", stage).get("metrics", []):
            path, options = next(iter(entry.items()))
            assert options.get("persist") is True, f"{name}: metric {path} is deleted before its stage runs"
    validate_out = spec["stages"]["validate"]["outs"][0]
    assert isinstance(validate_out, dict) and validate_out["runs/validate/params.json"] == {"persist": True}
