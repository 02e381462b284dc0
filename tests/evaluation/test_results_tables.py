"""The generated results tables: the committed documents equal what the committed metrics make,
and a metric edited by hand makes the check fail."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
import yaml

from ucfnet.cli import main
from ucfnet.evaluation.results_tables import (
    DOCUMENTS,
    LABEL_SOURCES,
    SOURCES,
    WEIGHTS_METRICS,
    block_names,
    stale_documents,
)
from ucfnet.evaluation.seeds import NOT_A_VARIANT, SEED_KEY, _flatten, default_variant, per_seed, ran_value

ROOT = Path(__file__).resolve().parents[2]


def _copy_project(tmp_path: Path) -> Path:
    label_sources = [path.relative_to(ROOT).as_posix() for path in ROOT.glob(LABEL_SOURCES)]
    for relative in [*DOCUMENTS, *SOURCES.values(), *label_sources]:
        source = ROOT / relative
        if source.exists():
            (tmp_path / relative).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(source, tmp_path / relative)
    if (ROOT / WEIGHTS_METRICS).is_dir():
        shutil.copytree(ROOT / WEIGHTS_METRICS, tmp_path / WEIGHTS_METRICS)
    return tmp_path


def test_committed_documents_equal_their_generated_tables():
    assert stale_documents(ROOT) == [], "run `ucfnet results` and commit the documents"


def test_readme_and_results_carry_the_default_table():
    for document in ("README.md", "docs/results.md"):
        names = block_names((ROOT / document).read_text())
        assert "default-results" in names, document


def test_a_hand_edited_metric_fails_the_check(tmp_path, capsys):
    project = _copy_project(tmp_path)
    path = project / "metrics/evaluate.json"
    payload = json.loads(path.read_text())
    target = next(iter(payload))
    payload[target]["pretrained"]["bad2"] += 1.0
    payload[target]["pretrained"]["d1_all"] += 1.0
    path.write_text(json.dumps(payload))
    assert main(["results", "--check", "--root", str(project)]) == 2
    assert "README.md" in capsys.readouterr().err
    assert main(["results", "--root", str(project)]) == 0
    assert main(["results", "--check", "--root", str(project)]) == 0


def test_the_camera_walkthrough_block_is_its_committed_json(tmp_path, capsys):
    project = _copy_project(tmp_path)
    path = project / SOURCES["camera"]
    if not path.exists():
        pytest.skip("no metrics/camera_walkthrough.json committed")
    text = (project / "docs/own-camera.md").read_text()
    walk = json.loads(path.read_text())
    assert f"{walk['round']['adapted_scores']['d1_all']:.2f} %" in text and "refused" in text
    walk["pretrained_maps"]["pairs"]["pairs_per_second"] += 1.0
    path.write_text(json.dumps(walk))
    assert main(["results", "--check", "--root", str(project)]) == 2
    assert "docs/own-camera.md" in capsys.readouterr().err
    path.unlink()  # absent: the block says so
    assert main(["results", "--root", str(project)]) == 0
    assert "No `metrics/camera_walkthrough.json` committed." in (project / "docs/own-camera.md").read_text()


def test_an_unknown_block_is_an_error(tmp_path, capsys):
    project = _copy_project(tmp_path)
    readme = project / "README.md"
    readme.write_text(readme.read_text() + "\n<!-- generated:nope by `ucfnet results`: do not edit -->\n"
                      "<!-- /generated:nope -->\n")
    assert main(["results", "--check", "--root", str(project)]) == 2
    assert "unknown generated block 'nope'" in capsys.readouterr().err


def test_committed_seeds_are_the_committed_default():
    """The default's experiments in metrics/seeds.json ran today's params.yaml (but their seed and
    thread count), every other variant differs from it only in the rounds or is of an earlier start
    (its `pretrain.init_checkpoint`, and the targets of then), and the seed of the committed run
    reproduces metrics/evaluate.json."""
    seeds_path = ROOT / SOURCES["seeds"]
    if not seeds_path.exists():
        pytest.skip("no metrics/seeds.json committed")
    seeds = json.loads(seeds_path.read_text())
    raw_params = yaml.safe_load((ROOT / "params.yaml").read_text())
    params = _flatten(raw_params)
    default = default_variant(seeds, raw_params)
    assert default is not None, "no variant of metrics/seeds.json ran params.yaml"
    for experiment in seeds["experiments"]:
        ran = experiment["params"]
        differ = {k for k in set(params) | set(ran) if params.get(k) != ran_value(ran, k)} - NOT_A_VARIANT
        if experiment["variant"] == default:
            assert not differ, f"{experiment['name']} ran other params: {sorted(differ)}"
        elif "pretrain.init_checkpoint" in differ:  # labelled with its start in the comparison table
            assert differ <= {"pretrain.init_checkpoint", "targets"} | {k for k in differ if k.startswith("rounds.")}
        else:
            assert differ and all(k.startswith("rounds.") for k in differ), (experiment["name"], sorted(differ))
    evaluate = json.loads((ROOT / "metrics/evaluate.json").read_text())
    for target, per_model in evaluate.items():
        for model, values in per_model.items():
            name = f"eval/{target}/{model}/d1_all"
            committed = per_seed(seeds, default, name)[params[SEED_KEY]]
            assert committed == pytest.approx(values["d1_all"], abs=1e-9), name


def test_a_variant_of_another_start_says_so_in_the_comparison():
    from ucfnet.evaluation.results_tables import variant_name

    def experiment(variant: str, start: str) -> dict:
        return {"variant": variant, "params": {"pretrain.init_checkpoint": start, "rounds.r1.filter": "sgbm",
                                               "rounds.r1.threshold": 1.0, "rounds.r1.init_model": "a"}}

    payload = {"experiments": [experiment("new", "weights/new.pt"), experiment("old", "weights/old.pt")]}
    assert variant_name(payload, "old", "weights/new.pt") == (
        "r1 `sgbm` t = 1.0, from `weights/old.pt`, not the default's start")
    assert variant_name(payload, "new", "weights/new.pt") == "r1 `sgbm` t = 1.0"
    dense = {"variant": "dense", "params": {"rounds.r1.filter": "pixel", "rounds.r1.threshold": 0.9,
                                            "rounds.r1.density": 0.848, "rounds.r1.init_model": "a"}}
    assert variant_name({"experiments": [dense]}, "dense") == "r1 `pixel` at density 0.848"


def test_a_variant_names_the_schedule_settings_it_does_not_share_with_the_default():
    from ucfnet.evaluation.results_tables import variant_name

    rule = {f"rounds.{name}.{key}": value for name in ("r1", "r2")
            for key, value in (("filter", "sgbm_area"), ("threshold", 0.2), ("init_model", name), ("lr", 1e-4))}
    default = {**rule, "rounds.r1.batch_norm": "frozen", "rounds.r2.batch_norm": "frozen",
               "rounds.r1.source_fraction": 0.5, "rounds.r2.source_fraction": 0.0, "rounds.r1.trunk": "volumes"}
    older = {**rule, "rounds.r1.lr": 0.0005}  # ran before the remedies existed: they were off
    payload = {"experiments": [{"variant": "new", "params": default}, {"variant": "old", "params": older}]}
    assert variant_name(payload, "old", default=default) == (
        "r1 `sgbm_area` t = 0.2, r2 `sgbm_area` t = 0.2, r1 lr 0.0005, batch_norm train, trunk all,"
        " source_fraction 0.0, r2 batch_norm train")
    assert variant_name(payload, "old") == "r1 `sgbm_area` t = 0.2, r2 `sgbm_area` t = 0.2"


def test_a_round_option_an_experiment_predates_counts_as_its_default():
    assert ran_value({}, "rounds.r1.l2sp") == 0.0
    assert ran_value({}, "rounds.r2.augment") == "paper"
    assert ran_value({}, "rounds.r1.teacher.maps") == "data/teachers/none"  # a key of a section
    assert ran_value({}, "rounds.r1.teacher.lrc_px") is None
    assert ran_value({"rounds.r1.l2sp": 0.5}, "rounds.r1.l2sp") == 0.5
    assert ran_value({}, "rounds.r1.predict_model") is None  # required: no default to count as
    assert ran_value({}, "model.width") is None
