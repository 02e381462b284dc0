"""`pretrain.init_checkpoint`: pre-training starts from a given ucfnet checkpoint (e.g. an imported CFNet)."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
import yaml

from stages.pretrain import initial_model
from ucfnet.config import parse_params
from ucfnet.errors import CheckpointError, ConfigError
from ucfnet.io.checkpoints import save_checkpoint
from ucfnet.models.stereo.network import UCFNet

TINY = Path(__file__).resolve().parents[1] / "fixtures" / "params_tiny.yaml"


def _params(**pretrain: object):
    data = yaml.safe_load(TINY.read_text())
    if "init_checkpoint" in pretrain:
        pretrain = {"init_format": "ucfnet", **pretrain}  # the tiny profile pre-trains from scratch
    data["pretrain"].update(pretrain)
    return parse_params(data)


def _network(params, **changes: object) -> UCFNet:
    model = params.model
    config = {"max_disp": model.max_disp, "width": model.width, "cascade_planes": model.cascade_planes,
              "refinement": model.refinement, **changes}
    return UCFNet(activation="mish", **config)


def test_pretraining_starts_from_the_checkpoints_weights(tmp_path: Path) -> None:
    params = _params()
    saved = _network(params)
    path = save_checkpoint(tmp_path / "init.pt", stereo=saved)
    model = initial_model(_params(init_checkpoint=str(path)))
    for name, value in saved.state_dict().items():
        assert torch.equal(model.state_dict()[name], value), name
    fresh = initial_model(params)
    assert not all(torch.equal(fresh.state_dict()[n], v) for n, v in saved.state_dict().items())


def test_a_checkpoint_of_another_architecture_names_each_difference(tmp_path: Path) -> None:
    params = _params()
    path = save_checkpoint(tmp_path / "wide.pt", stereo=_network(params, width=params.model.width * 2,
                                                                 max_disp=params.model.max_disp * 2))
    with pytest.raises(CheckpointError, match=r"wide\.pt.*width .*\(model\.width .*max_disp|wide\.pt.*max_disp"):
        initial_model(_params(init_checkpoint=str(path)))


def test_no_training_is_allowed_only_with_an_init_checkpoint() -> None:
    none = {"relu_epochs": 0, "mish_epochs": 0, "refine_epochs": 0}
    with pytest.raises(ConfigError, match="init_checkpoint"):
        _params(**none)
    with pytest.raises(ConfigError, match="scratch"):
        _params(init_checkpoint="runs/cfnet.pt", init_format="scratch", **none)
    assert _params(init_checkpoint="runs/cfnet.pt", **none).pretrain.init_checkpoint == "runs/cfnet.pt"


def test_a_run_of_zero_steps_still_writes_its_live_folder(tmp_path) -> None:
    """The default starts from the shipped weights with every *_epochs 0: pretrain trains nothing,
    and DVC still needs its `runs/pretrain/live` out to exist."""
    from ucfnet.training.schedules import LoopOptions, PretrainSchedule
    from ucfnet.training.stereo import pretrain

    section = _params(init_checkpoint="x.pt", relu_epochs=0, mish_epochs=0, refine_epochs=0).pretrain
    schedule = PretrainSchedule.from_params(section, n_items=4, refinement=True)
    model = UCFNet(max_disp=32, width=0.125, cascade_planes=[4, 4])
    live = tmp_path / "runs" / "pretrain" / "live"
    result = pretrain(model, list(range(4)), schedule, LoopOptions(progress=False), live_dir=live)
    assert result.global_step == 0 and live.is_dir()
