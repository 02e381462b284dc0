"""End to end: `dvc repro` of ``params/paper.yaml`` itself, shrunk only in its size knobs.

The paper's method as the profile states it: the area filter in both rounds, the 1/2 stage's σ, one
crop per image, round 2 fine-tuning the *pre-trained* model again on the labels of round 1's model,
and the area net adapted in each round. Sizes (images, widths, epochs, crops, batches, SGBM's range,
the targets' scale) come from the tiny profile so the run takes a couple of minutes; every method key
stays the paper's, and a test fails if the two profiles stop sharing them. One exception, a size
effect: a 20-step network's U_area sits near 0.5 everywhere (0.51–0.54 on the tiny target), so the
paper's U_area < 0.2 keeps no pixel and the rounds would train nothing; here the area filter cuts at
the tiny profile's own area threshold (its r2, 0.9). Marked slow, like the default's tiny run.
"""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
import yaml
from test_pipeline_dvc import ALL_STAGES, ROOT, TINY, make_project, ran_stages, run

from ucfnet.io.checkpoints import load_checkpoint
from ucfnet.io.checksums import file_checksum
from ucfnet.pseudo_labels.store import read_label_table
from ucfnet.spec_options import split_options

PAPER = ROOT / "params" / "paper.yaml"

pytestmark = pytest.mark.slow

#: the size knobs taken from the tiny profile, as (section, keys); None = the whole section
SIZE_KEYS = {
    "prepare": None,
    "model": ("max_disp", "width"),
    "area_model": ("width",),
    "pretrain": ("crop", "batch_size", "relu_epochs", "mish_epochs", "refine_epochs", "checkpoint_every"),
    "area_net": ("crop", "batch_size", "epochs", "checkpoint_every"),
    "mono": ("test_pairs", "width", "max_depth", "crop", "batch_size", "epochs"),
    "sgbm": ("num_disparities",),
}
ROUND_SIZE_KEYS = ("epochs", "refine_epochs", "area_epochs", "crop", "batch_size")


def paper_at_tiny_size() -> dict:
    """``params/paper.yaml`` with the tiny profile's sizes and nothing else changed."""
    paper, tiny = yaml.safe_load(PAPER.read_text()), yaml.safe_load(TINY.read_text())
    for section, keys in SIZE_KEYS.items():
        if keys is None:
            paper[section] = tiny[section]
        else:
            paper[section].update({key: tiny[section][key] for key in keys})
    for name, entry in paper["rounds"].items():
        entry.update({key: tiny["rounds"][name][key] for key in ROUND_SIZE_KEYS})
    # the same datasets at the scale the tiny max_disp needs (a spec option: `?scale=`, docs/own-camera.md)
    paper["targets"], paper["evaluate"]["targets"] = tiny["targets"], tiny["evaluate"]["targets"]
    for entry in paper["rounds"].values():
        entry["threshold"] = tiny_area_threshold()
    return paper


def tiny_area_threshold() -> float:
    """The tiny profile's U_area cut (its round with the area filter): the one a 20-step net can pass."""
    (threshold,) = {entry["threshold"] for entry in yaml.safe_load(TINY.read_text())["rounds"].values()
                    if entry["filter"] == "area"}
    return threshold


def test_the_shrunk_profile_keeps_every_method_key_of_the_paper():
    paper, shrunk = yaml.safe_load(PAPER.read_text()), paper_at_tiny_size()
    for name in ("r1", "r2"):
        for key in ("filter", "predict_model", "init_model", "sampling", "lr", "area_lr"):
            assert shrunk["rounds"][name][key] == paper["rounds"][name][key], (name, key)
        assert paper["rounds"][name]["threshold"] == 0.2, name
        assert shrunk["rounds"][name]["threshold"] == tiny_area_threshold(), name
    assert shrunk["rounds"]["r2"]["init_model"] == "runs/area_net/model.pt"
    assert shrunk["rounds"]["r2"]["predict_model"] == "runs/rounds/r1/model.pt"
    assert shrunk["model"]["pixel_uncertainty"] == "final_stage"
    assert shrunk["pretrain"]["init_format"] == "scratch"  # from a seeded network (DVC cannot template a null dep)
    assert [split_options(spec)[0] for spec in shrunk["targets"]] == [split_options(spec)[0]
                                                                        for spec in paper["targets"]]
    assert [split_options(spec)[0] for spec in shrunk["evaluate"]["targets"]] == paper["evaluate"]["targets"]


@pytest.fixture(scope="module")
def paper_project(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_project(tmp_path_factory.mktemp("ucfnet-paper"), yaml.safe_dump(paper_at_tiny_size(), sort_keys=False),
                        "paper profile at tiny size")


def test_the_paper_profile_runs_end_to_end(paper_project: Path) -> None:
    result = run(["dvc", "repro"], paper_project)
    assert ran_stages(result.stdout) == ALL_STAGES
    runs = paper_project / "runs"
    pretrained, round1 = runs / "area_net" / "model.pt", runs / "rounds" / "r1" / "model.pt"
    # each round's labels: the area filter, predicted by the model the paper names
    for name, predictor in (("r1", pretrained), ("r2", round1)):
        table = read_label_table(runs / "rounds" / name / "labels")
        assert set(table["filter"]) == {"area"} and set(table["threshold"]) == {tiny_area_threshold()}, name
        assert table["usable"].any(), f"{name}: the area filter kept no pixel"
        assert set(table["model_checksum"]) == {file_checksum(predictor)}, name
    # round 2 starts from the pre-trained model, so its labels differ from round 1's
    assert (runs / "rounds" / "r1" / "labels" / "labels.parquet").read_bytes() != (
        runs / "rounds" / "r2" / "labels" / "labels.parquet").read_bytes()
    # the area net is adapted in each round (area_epochs > 0): its weights leave the pre-trained ones
    start = load_checkpoint(pretrained).area.state_dict()
    for name in ("r1", "r2"):
        adapted = load_checkpoint(runs / "rounds" / name / "model.pt").area.state_dict()
        assert any(not torch.equal(start[key], adapted[key]) for key in start), name
    for path in ("metrics/evaluate.json", "metrics/mono.json", "metrics/rounds/r2/label_sources.json",
                 "docs/report/report.md"):
        assert (paper_project / path).is_file(), path
    assert "Label sources per round" in (paper_project / "docs" / "report" / "report.md").read_text()
