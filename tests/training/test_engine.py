"""The generic training loop: reproducibility, data stream, freezing, logging, checkpoints."""

from __future__ import annotations

import csv
import random
from pathlib import Path

import numpy as np
import pytest
import torch
from fakes import TinyData, TinyNet, l2_loss, run_tiny, tiny_phases
from pydantic import ValidationError
from torch import nn

from ucfnet.config import AreaNetParams
from ucfnet.errors import CheckpointError, DatasetError
from ucfnet.io.checkpoints import read_checkpoint_payload
from ucfnet.runtime import seeding
from ucfnet.training.distributed import DistributedContext
from ucfnet.training.engine import Phase, TrainingError, _StreamBatches, set_trainable, train
from ucfnet.training.schedules import AreaSchedule, LoopOptions, epochs_to_steps, lr_at, milestone_steps


def _same_weights(a: nn.Module, b: nn.Module) -> bool:
    return all(torch.equal(x, y) for x, y in zip(a.state_dict().values(), b.state_dict().values()))


def _tsv(path: Path) -> list[dict[str, str]]:
    with open(path, encoding="utf-8") as handle:
        return list(csv.DictReader(handle, delimiter="\t"))


def test_same_config_gives_same_losses_and_weights() -> None:
    net_a, run_a = run_tiny(None, None)
    net_b, run_b = run_tiny(None, None)
    assert run_a.losses == run_b.losses and len(run_a.losses) == 10
    assert _same_weights(net_a, net_b)
    net_c, run_c = run_tiny(None, None, seed=4)
    assert run_c.losses != run_a.losses
    assert not _same_weights(net_a, net_c)


def test_dataloader_workers_give_the_same_run() -> None:
    net_a, run_a = run_tiny(None, None, steps_a=4, steps_b=1)
    net_b, run_b = run_tiny(None, None, steps_a=4, steps_b=1, workers=1)
    assert run_a.losses == run_b.losses and _same_weights(net_a, net_b)


def test_stream_covers_each_item_once_per_epoch_and_shards_the_global_batch() -> None:
    single = list(_StreamBatches(7, seed=0, batch_size=4, ctx=DistributedContext(), first=0, last=7))
    keys = [key for batch in single for key in batch]  # 28 positions = 4 epochs of 7
    for epoch in range(4):
        assert sorted(i for e, i in keys if e == epoch) == list(range(7))
    assert [i for e, i in keys if e == 1] != [i for e, i in keys if e == 0]  # reshuffled
    ranks = [list(_StreamBatches(7, 0, 2, DistributedContext(rank=r, world_size=2), 0, 7)) for r in (0, 1)]
    assert [a + b for a, b in zip(*ranks)] == single
    resumed = list(_StreamBatches(7, seed=0, batch_size=4, ctx=DistributedContext(), first=3, last=7))
    assert resumed == single[3:]


def test_tiny_data_is_a_function_of_seed_epoch_index() -> None:
    data = TinyData(3, seed=1)
    first = data[2]["image"]
    data.set_epoch(1)
    other_epoch = data[2]["image"]
    data.set_epoch(0)
    assert torch.equal(first, data[2]["image"])
    assert not torch.equal(first, other_epoch)


def test_dataset_is_told_the_epoch_of_every_item() -> None:
    data = TinyData(3)
    net = TinyNet(dropout=0.0)
    phase = Phase(name="a", steps=4, lr=1e-3, network=net, parameters=net.parameters, loss=l2_loss)
    train({"mono": net}, [phase], data, LoopOptions(batch_size=2, device="cpu", progress=False))
    # 8 positions over 3 items: epochs 0, 0, 0, 1, 1, 1, 2, 2
    assert [e for e, _ in data.seen_epochs] == [0, 0, 0, 1, 1, 1, 2, 2]


def test_lr_milestones_scale_with_the_run_length() -> None:
    paper = AreaNetParams().milestones  # the schema's default: the paper's 10, 12, 14 of 15 epochs
    assert milestone_steps(15, paper) == [10, 12, 14]
    assert milestone_steps(300, paper) == [200, 240, 280]
    assert AreaSchedule.from_params(AreaNetParams(epochs=15, batch_size=1), n_items=1).milestones == paper
    lrs = [lr_at(s, 1e-3, 15, paper) for s in range(15)]
    assert lrs[9] == 1e-3 and lrs[10] == 5e-4 and lrs[12] == 2.5e-4 and lrs[14] == 1.25e-4
    assert epochs_to_steps(2, n_items=5, global_batch=2) == 5
    with pytest.raises(ValidationError, match="milestones must increase"):
        AreaNetParams(milestones=(0.8, 0.5))


def test_dvclive_curves_per_step_without_dvc_side_effects(tmp_path: Path) -> None:
    live = tmp_path / "runs" / "live"
    run_tiny(None, live, steps_a=4, steps_b=2)
    loss = _tsv(live / "plots" / "metrics" / "loss.tsv")
    lr = _tsv(live / "plots" / "metrics" / "lr.tsv")
    assert [int(r["step"]) for r in loss] == list(range(6))
    assert [float(r["lr"]) for r in lr] == [1e-2, 1e-2, 5e-3, 5e-3, 5e-3, 5e-3]
    assert (live / "metrics.json").is_file()
    assert not list(tmp_path.rglob("dvc.yaml"))


def test_checkpoint_is_weights_only_and_holds_resume_state(tmp_path: Path) -> None:
    ckpt = tmp_path / "resume.pt"
    run_tiny(ckpt, None, steps_a=3, steps_b=2, every=2)
    payload = torch.load(ckpt, weights_only=True)
    training = payload["training"]
    assert training["global_step"] == 5 and training["complete"] is True and training["phase"] == "b"
    assert isinstance(training["rng"]["torch"], torch.Tensor)
    assert isinstance(training["rng"]["numpy"]["keys"], torch.Tensor)
    assert "state" in training["optimizer"] and payload["mono"]["class"] == "TinyNet"
    # a finished run resumes to "nothing left to do" with the same weights
    net, again = run_tiny(ckpt, None, steps_a=3, steps_b=2, every=2)
    assert again.resumed_from == 5 and again.losses == []
    assert all(torch.equal(v, payload["mono"]["state"][k]) for k, v in net.state_dict().items())


def test_resume_after_a_crash_matches_an_uninterrupted_run(tmp_path: Path) -> None:
    reference, _ = run_tiny(None, None, steps_a=5, steps_b=3, every=3)

    class SimulatedCrashError(Exception):
        pass

    class CrashingData(TinyData):
        def __getitem__(self, index: int) -> dict[str, object]:
            if len(self.seen_epochs) >= 2 * 4:  # inside step 4, after the checkpoint of step 3
                raise SimulatedCrashError
            return super().__getitem__(index)

    torch.manual_seed(1234)
    net = TinyNet()
    options = LoopOptions(seed=3, batch_size=2, device="cpu", checkpoint_every=3, progress=False)
    ckpt = tmp_path / "resume.pt"
    with pytest.raises(SimulatedCrashError):
        train({"mono": net}, tiny_phases(net, 5, 3), CrashingData(5, seed=3), options, checkpoint=ckpt,
              live_dir=tmp_path / "live")
    assert read_checkpoint_payload(ckpt)["training"]["global_step"] == 3
    resumed, result = run_tiny(ckpt, tmp_path / "live", steps_a=5, steps_b=3, every=3)
    assert result.resumed_from == 3 and result.global_step == 8
    assert _same_weights(resumed, reference)
    # the curves continue where the checkpoint was, without duplicated steps
    assert [int(r["step"]) for r in _tsv(tmp_path / "live" / "plots" / "metrics" / "loss.tsv")] == list(range(8))


def test_resume_refuses_a_checkpoint_of_another_schedule(tmp_path: Path) -> None:
    ckpt = tmp_path / "resume.pt"
    run_tiny(ckpt, None, steps_a=2, steps_b=1)
    with pytest.raises(CheckpointError, match="another schedule"):
        run_tiny(ckpt, None, steps_a=3, steps_b=1)


def test_resume_with_another_network_config_names_the_differing_keys_in_one_line(tmp_path: Path) -> None:
    ckpt = tmp_path / "resume.pt"
    run_tiny(ckpt, None, steps_a=2, steps_b=1)
    with pytest.raises(CheckpointError) as error:
        run_tiny(ckpt, None, steps_a=2, steps_b=1, dropout=0.3)
    message = str(error.value)
    assert message.endswith("the mono network was built with another dropout (saved 0.2, this run 0.3)"), message
    assert "channels" not in message and "\n" not in message


def test_frozen_batch_norm_keeps_its_statistics() -> None:
    net = nn.Sequential(nn.Conv2d(3, 4, 3), nn.BatchNorm2d(4), nn.Conv2d(4, 1, 1))
    set_trainable([net], net[2].parameters())
    assert net.training and not net[1].training
    assert not net[0].weight.requires_grad and net[2].weight.requires_grad
    before = net[1].running_mean.clone()
    net(torch.rand(2, 3, 6, 6))
    assert torch.equal(before, net[1].running_mean)


def test_user_errors_are_clear() -> None:
    net = TinyNet()
    phase = Phase(name="a", steps=1, lr=1e-3, network=net, parameters=net.parameters, loss=l2_loss)
    with pytest.raises(DatasetError, match="empty"):
        train({"mono": net}, [phase], TinyData(0), LoopOptions(device="cpu", progress=False))

    def nan_loss(model: nn.Module, batch: dict) -> tuple[torch.Tensor, dict]:
        return model(batch["image"]).sum() * float("nan"), {}

    bad = Phase(name="a", steps=1, lr=1e-3, network=net, parameters=net.parameters, loss=nan_loss)
    with pytest.raises(TrainingError, match="loss is nan"):
        train({"mono": net}, [bad], TinyData(2), LoopOptions(device="cpu", progress=False))


def test_rng_state_round_trips() -> None:
    seeding.seed_globals(5)
    state = seeding.capture_rng_state()
    expected = (torch.rand(3), float(np.random.rand()), random.random())
    seeding.seed_globals(6)
    seeding.restore_rng_state(state)
    got = (torch.rand(3), float(np.random.rand()), random.random())
    assert torch.equal(expected[0], got[0]) and expected[1:] == got[1:]
