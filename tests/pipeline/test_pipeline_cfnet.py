"""The CFNet route (``params/cfnet.yaml``): pretrain starts from a checkpoint of CFNet's published code.

The stage converts ``pretrain.init_checkpoint`` as ``ucfnet import-cfnet`` does and trains 0 steps,
and DVC tracks the CFNet file as a dependency of pretrain (``${pretrain.init_checkpoint}`` in
dvc.yaml). The CFNet file is the interop tests' fake SceneFlow checkpoint: every name and shape of
CFNet's, seeded values. The DVC part runs ``dvc repro pretrain`` on the tiny profile with the
profile's pretrain section and a width-1.0 network (CFNet's), in a throwaway copy of the repo.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest
import torch
import yaml
from test_pipeline_dvc import ROOT, TINY, make_project, ran_stages, run

from stages.pretrain import initial_model
from ucfnet.config import parse_params
from ucfnet.errors import CheckpointError, ConfigError
from ucfnet.interop.cfnet import convert_cfnet_checkpoint
from ucfnet.io.checkpoints import load_checkpoint
from ucfnet.io.checksums import file_checksum

sys.path.insert(0, str(ROOT / "tests" / "interop"))
from test_import_cfnet import _fake_cfnet_state  # the interop tests' CFNet-layout state dict

PROFILE = ROOT / "params" / "cfnet.yaml"
CFNET_FILE = "data/cfnet/sceneflow.ckpt"


@pytest.fixture(autouse=True)
def _one_thread() -> None:
    torch.set_num_threads(1)


def write_cfnet_checkpoint(path: Path, seed_shift: float = 0.0) -> Path:
    """CFNet's own layout: ``{"epoch", "model"}`` with ``module.``-prefixed names."""
    state = _fake_cfnet_state()
    if seed_shift:
        name = next(name for name, tensor in state.items() if tensor.is_floating_point() and tensor.dim() >= 2)
        state[name] = state[name] + seed_shift
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save({"epoch": 19, "model": state}, path)
    return path


def cfnet_at_tiny_size() -> dict:
    """The tiny profile with ``params/cfnet.yaml``'s pretrain start and CFNet's width."""
    tiny, profile = yaml.safe_load(TINY.read_text()), yaml.safe_load(PROFILE.read_text())
    keys = ("init_format", "init_checkpoint", "relu_epochs", "mish_epochs", "refine_epochs")
    tiny["pretrain"].update({key: profile["pretrain"][key] for key in keys})
    tiny["model"]["width"] = 1.0
    return tiny


def test_the_profile_starts_from_cfnet_with_no_pretraining() -> None:
    params = parse_params(yaml.safe_load(PROFILE.read_text()))
    section = params.pretrain
    assert (section.init_format, section.init_path) == ("cfnet", CFNET_FILE)
    assert section.relu_epochs + section.mish_epochs + section.refine_epochs == 0
    paper = yaml.safe_load((ROOT / "params" / "paper.yaml").read_text())
    profile = yaml.safe_load(PROFILE.read_text())
    assert profile["model"] == paper["model"] and profile["rounds"] == paper["rounds"]
    assert "${pretrain.init_checkpoint}" in (ROOT / "dvc.yaml").read_text()


def test_the_stage_converts_the_cfnet_checkpoint(tmp_path: Path) -> None:
    path = write_cfnet_checkpoint(tmp_path / "sceneflow.ckpt")
    data = cfnet_at_tiny_size()
    data["pretrain"]["init_checkpoint"] = str(path)
    model = initial_model(parse_params(data))
    expected = convert_cfnet_checkpoint(path, max_disp=data["model"]["max_disp"]).network.state_dict()
    assert model.state_dict().keys() == expected.keys()
    for name, value in expected.items():
        assert torch.equal(model.state_dict()[name], value), name
    assert model.config["activation"] == "mish" and model.config["max_disp"] == data["model"]["max_disp"]


def test_a_cfnet_start_needs_cfnets_width_and_a_file(tmp_path: Path) -> None:
    data = cfnet_at_tiny_size()
    data["pretrain"]["init_checkpoint"] = str(write_cfnet_checkpoint(tmp_path / "sceneflow.ckpt"))
    data["model"]["width"] = 0.125
    with pytest.raises(CheckpointError, match=r"sceneflow\.ckpt.*width 1\.0 \(model\.width 0\.125\)"):
        initial_model(parse_params(data))
    data["pretrain"]["init_checkpoint"] = None
    with pytest.raises(ConfigError, match="init_format cfnet"):
        parse_params(data)


@pytest.mark.slow
def test_dvc_repro_starts_pretrain_from_the_tracked_cfnet_file(tmp_path: Path) -> None:
    project = make_project(tmp_path, yaml.safe_dump(cfnet_at_tiny_size(), sort_keys=False), "cfnet route")
    cfnet = write_cfnet_checkpoint(project / CFNET_FILE)
    result = run(["dvc", "repro", "pretrain"], project)
    assert "pretrain" in ran_stages(result.stdout)
    saved = load_checkpoint(project / "runs" / "pretrain" / "model.pt")
    expected = convert_cfnet_checkpoint(cfnet, max_disp=saved.stereo.max_disp).network.state_dict()
    for name, value in expected.items():
        assert torch.equal(saved.stereo.state_dict()[name], value), name
    metrics = json.loads((project / "metrics" / "pretrain.json").read_text())
    assert metrics["steps"] == 0 and metrics["init_format"] == "cfnet"
    assert metrics["init_sha256"] == file_checksum(cfnet)
    lock = yaml.safe_load((project / "dvc.lock").read_text())
    assert CFNET_FILE in {dep["path"] for dep in lock["stages"]["pretrain"]["deps"]}
    assert "pretrain" not in ran_stages(run(["dvc", "repro", "pretrain"], project).stdout)
    write_cfnet_checkpoint(cfnet, seed_shift=0.5)  # another CFNet file: pretrain is stale and runs again
    assert "changed deps" in run(["dvc", "status", "pretrain"], project).stdout
    assert "pretrain" in ran_stages(run(["dvc", "repro", "pretrain"], project).stdout)
