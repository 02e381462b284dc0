"""The paper's training stages on tiny real networks and a tiny synthetic domain (CPU, seconds).

Checks what is trained and what is frozen in every phase, the ReLU → Mish switch, the area-net
target, adaptation on sparse pseudo-labels, the mono depth targets, and a resumed pre-training
that matches an uninterrupted one.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
from torch import nn

from ucfnet.config import AreaNetParams, MonoParams, PretrainParams, RoundParams
from ucfnet.data.formats import read_disparity, write_kitti_disparity
from ucfnet.data.specs import resolve_dataset
from ucfnet.data.synthetic import generate_synthetic_domain
from ucfnet.errors import CheckpointError, ConfigError, DatasetError
from ucfnet.models.area.network import AreaUncertaintyNet
from ucfnet.models.mono import MonoDepthNet
from ucfnet.models.stereo.network import StereoNetworkError, UCFNet
from ucfnet.training.area import train_area_net
from ucfnet.training.ema import EmaTeacher
from ucfnet.training.mono import DepthTargets, train_mono
from ucfnet.training.schedules import AdaptSchedule, AreaSchedule, LoopOptions, MonoSchedule, PretrainSchedule
from ucfnet.training.stereo import adapt, anchored_loss, pretrain, stereo_dataset

CROP = (32, 64)
OPTIONS = LoopOptions(seed=0, batch_size=1, device="cpu", checkpoint_every=2, progress=False)

# the schedules as the stages build them, from the params schema's defaults (the paper's values)
PRETRAIN, AREA, MONO = PretrainParams(), AreaNetParams(), MonoParams()
ROUND = RoundParams(predict_model="unused", init_model="unused")


def _pretrain_schedule(relu_steps: int, mish_steps: int, refine_steps: int) -> PretrainSchedule:
    return PretrainSchedule(relu_steps, mish_steps, refine_steps, lr=PRETRAIN.lr, refine_lr=PRETRAIN.refine_lr,
                            stage_weights=PRETRAIN.loss_weights)


def _area_schedule(steps: int) -> AreaSchedule:
    return AreaSchedule(steps, lr=AREA.lr, milestones=AREA.milestones, delta=AREA.delta)


def _adapt_schedule(trunk_steps: int, refine_steps: int, area_steps: int, **remedies: Any) -> AdaptSchedule:
    return AdaptSchedule(trunk_steps, refine_steps, area_steps, trunk_lr=ROUND.lr, refine_lr=ROUND.refine_lr,
                         area_lr=ROUND.area_lr, area_milestones=AREA.milestones, delta=AREA.delta,
                         stage_weights=PRETRAIN.loss_weights, **remedies)


def _mono_schedule(steps: int) -> MonoSchedule:
    return MonoSchedule(steps, lr=MONO.lr, silog_lambda=MONO.silog_lambda)


@pytest.fixture(scope="module")
def pairs(tmp_path_factory: pytest.TempPathFactory) -> list:
    root = tmp_path_factory.mktemp("synthetic")
    generate_synthetic_domain(root / "source", "source", n_pairs=3, height=40, width=80, max_disparity=24.0,
                              seed=0)
    return resolve_dataset(f"middlebury:{root / 'source'}", root)


def _stereo() -> UCFNet:
    torch.manual_seed(0)
    return UCFNet(max_disp=32, width=0.125)


def _area() -> AreaUncertaintyNet:
    torch.manual_seed(1)
    return AreaUncertaintyNet(width=0.125, disparity_scale=32.0)


def _snapshot(params) -> list[torch.Tensor]:
    return [p.detach().clone() for p in params]


def _changed(before: list[torch.Tensor], params) -> bool:
    return any(not torch.equal(b, p.detach()) for b, p in zip(before, params))


def _same_state(a: nn.Module, b: nn.Module) -> bool:
    return all(torch.equal(x, y) for x, y in zip(a.state_dict().values(), b.state_dict().values()))


class SimulatedCrashError(Exception):
    pass


def _interrupting(pairs: list, crash_at: int, **options: Any) -> Any:
    """``stereo_dataset(pairs, CROP, …)`` whose ``crash_at``-th item fetched raises SimulatedCrashError."""

    class Interrupting(type(stereo_dataset(pairs, CROP, augment=True, seed=0))):
        fetched = 0

        def __getitem__(self, index: int):
            Interrupting.fetched += 1
            if Interrupting.fetched == crash_at:
                raise SimulatedCrashError
            return super().__getitem__(index)

    return Interrupting(pairs, CROP, augment=True, seed=0, **options)


def test_pretrain_switches_activation_and_freezes_the_trunk_for_refinement(pairs: list, tmp_path: Path) -> None:
    data = stereo_dataset(pairs, CROP, augment=True, seed=0)
    model = _stereo()
    seen: list[tuple[str, str]] = []
    original = model.set_activation

    def record(kind: str) -> None:
        seen.append(("set", kind))
        original(kind)

    model.set_activation = record  # type: ignore[method-assign]
    trunk_before = _snapshot(model.trunk_parameters())
    schedule = _pretrain_schedule(1, 1, 0)
    result = pretrain(model, data, schedule, OPTIONS, live_dir=tmp_path / "live")
    assert [k for _, k in seen] == ["relu", "mish"] and model.config["activation"] == "mish"
    assert result.global_step == 2 and all(np.isfinite(result.losses))
    assert _changed(trunk_before, model.trunk_parameters())
    assert (tmp_path / "live" / "plots" / "metrics" / "stage1.tsv").is_file()

    trunk_state = {k: v.clone() for k, v in model.state_dict().items() if not k.startswith("refinement.")}
    refine_before = _snapshot(model.refinement_parameters())
    refine_only = _pretrain_schedule(0, 0, 2)
    pretrain(model, data, refine_only, OPTIONS)
    assert _changed(refine_before, model.refinement_parameters())
    # trunk weights AND batch-norm statistics untouched while the refinement trains
    after = model.state_dict()
    assert all(torch.equal(v, after[k]) for k, v in trunk_state.items())


def test_pretrain_resumes_to_the_same_weights(pairs: list, tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    schedule = _pretrain_schedule(3, 2, 1)
    reference = _stereo()
    pretrain(reference, stereo_dataset(pairs, CROP, augment=True, seed=0), schedule, OPTIONS)

    ckpt = tmp_path / "resume.pt"
    with pytest.raises(SimulatedCrashError):  # inside the ReLU phase, after the step-2 checkpoint
        pretrain(_stereo(), _interrupting(pairs, 3), schedule, OPTIONS, checkpoint=ckpt)
    fresh = _stereo()  # built with Mish by default; the checkpoint (ReLU phase) switches it back
    with caplog.at_level("INFO", logger="ucfnet.training.engine"):
        result = pretrain(fresh, stereo_dataset(pairs, CROP, augment=True, seed=0), schedule, OPTIONS, checkpoint=ckpt)
    assert result.resumed_from == 2 and result.global_step == 6
    assert "resumed from step 2 of 6" in caplog.text
    assert fresh.config == reference.config and _same_state(fresh, reference)


def test_area_net_trains_alone_on_the_error_mask(pairs: list) -> None:
    stereo, area = _stereo(), _area()
    stereo_state = {k: v.clone() for k, v in stereo.state_dict().items()}
    area_before = _snapshot(area.parameters())
    schedule = _area_schedule(3)
    result = train_area_net(stereo, area, stereo_dataset(pairs, CROP, augment=False, seed=0), schedule, OPTIONS)
    assert result.global_step == 3 and all(np.isfinite(result.losses))
    assert _changed(area_before, area.parameters())
    assert all(torch.equal(v, stereo.state_dict()[k]) for k, v in stereo_state.items())


def _labels(pairs: list, out: Path, keep_every: int = 3) -> dict[str, Path]:
    """Sparse pseudo-labels: every ``keep_every``-th row of the ground truth, 0 elsewhere."""
    paths = {}
    for pair in pairs:
        label = read_disparity(pair.disparity)
        label[np.arange(label.shape[0]) % keep_every != 0] = 0
        paths[pair.pair_id] = out / f"{pair.pair_id}.png"
        write_kitti_disparity(paths[pair.pair_id], label)
    return paths


def test_adapt_trains_trunk_then_refinement_then_area(pairs: list, tmp_path: Path) -> None:
    labels = _labels(pairs, tmp_path / "labels")
    data = stereo_dataset(pairs, CROP, augment=True, seed=0, label_paths=labels)
    model, area = _stereo(), _area()
    model.eval()  # a pre-trained model arrives in eval mode; the engine switches modes per phase
    refine_before, area_before = _snapshot(model.refinement_parameters()), _snapshot(area.parameters())
    trunk_before = _snapshot(model.trunk_parameters())
    schedule = _adapt_schedule(2, 0, 0)
    adapt(model, area, data, schedule, OPTIONS)
    assert _changed(trunk_before, model.trunk_parameters())
    assert not _changed(refine_before, model.refinement_parameters())
    assert not _changed(area_before, area.parameters())

    trunk_before = _snapshot(model.trunk_parameters())
    schedule = _adapt_schedule(0, 1, 2)
    result = adapt(model, area, data, schedule, OPTIONS, checkpoint=tmp_path / "adapt.pt")
    assert result.global_step == 3
    assert _changed(refine_before, model.refinement_parameters()) and _changed(area_before, area.parameters())
    assert not _changed(trunk_before, model.trunk_parameters())
    saved = torch.load(tmp_path / "adapt.pt", weights_only=True)
    assert saved["stereo"]["class"] == "UCFNet" and saved["area"]["class"] == "AreaUncertaintyNet"


def _batch_norm_statistics(model: nn.Module) -> list[torch.Tensor]:
    return [buffer.detach().clone() for module in model.modules() if isinstance(module, nn.modules.batchnorm._BatchNorm)
            for buffer in (module.running_mean, module.running_var)]


def test_adapt_with_batch_norm_frozen_keeps_every_statistic_and_still_trains(pairs: list, tmp_path: Path) -> None:
    data = stereo_dataset(pairs, CROP, augment=True, seed=0, label_paths=_labels(pairs, tmp_path / "labels"))
    for frozen in (False, True):
        model = _stereo()
        before, weights = _batch_norm_statistics(model), _snapshot(model.trunk_parameters())
        assert before, "the network has batch norms"
        adapt(model, None, data, _adapt_schedule(2, 1, 0, batch_norm_frozen=frozen), OPTIONS)
        moved = any(not torch.equal(b, a) for b, a in zip(before, _batch_norm_statistics(model)))
        assert moved is not frozen
        assert _changed(weights, model.trunk_parameters())  # the affine parameters and convolutions train


def test_l2sp_pulls_the_adapted_weights_toward_the_start(pairs: list, tmp_path: Path) -> None:
    data = stereo_dataset(pairs, CROP, augment=True, seed=0, label_paths=_labels(pairs, tmp_path / "labels"))
    distances = {}
    for weight in (0.0, 50.0):
        model = _stereo()
        start = _snapshot(model.trunk_parameters())
        adapt(model, None, data, _adapt_schedule(4, 0, 0, l2sp=weight), OPTIONS)
        distances[weight] = sum(float(((p.detach() - s) ** 2).sum()) for p, s in zip(model.trunk_parameters(), start))
    assert 0 < distances[50.0] < distances[0.0]


def test_a_trunk_part_adapts_alone_and_the_rest_of_the_network_stays_the_start(pairs: list, tmp_path: Path) -> None:
    data = stereo_dataset(pairs, CROP, augment=True, seed=0, label_paths=_labels(pairs, tmp_path / "labels"))
    model = _stereo()
    names = {id(p): n for n, p in model.named_parameters()}
    features = {names[id(p)] for p in model.trunk_parameters("features")}
    volumes = {names[id(p)] for p in model.trunk_parameters("volumes")}
    assert features and volumes and not features & volumes
    assert features | volumes == {names[id(p)] for p in model.trunk_parameters()}
    assert all(n.startswith("features.") for n in features)
    with pytest.raises(StereoNetworkError, match="trunk part"):
        next(model.trunk_parameters("heads"))
    for part, trained, kept in (("features", "features", "volumes"), ("volumes", "volumes", "features")):
        model = _stereo()
        before = {name: _snapshot(model.trunk_parameters(name)) for name in ("features", "volumes")}
        statistics = _batch_norm_statistics(model)
        adapt(model, None, data, _adapt_schedule(2, 0, 0, trunk_part=part), OPTIONS)
        assert _changed(before[trained], model.trunk_parameters(trained))
        assert not _changed(before[kept], model.trunk_parameters(kept))
        # the adapted part's batch norms still follow the batches
        assert any(not torch.equal(b, a) for b, a in zip(statistics, _batch_norm_statistics(model)))


class _Constant(nn.Module):
    """A stand-in stereo network: one learnable disparity everywhere."""

    def __init__(self, value: float) -> None:
        super().__init__()
        self.value = nn.Parameter(torch.tensor(value))

    def forward(self, left: torch.Tensor, right: torch.Tensor) -> dict[str, torch.Tensor]:
        return {"disparity": self.value.expand(left.shape[0], *left.shape[2:]).clone()}


def test_the_ema_teacher_averages_the_student_and_drops_the_pseudo_labels_it_disagrees_with() -> None:
    student = _Constant(10.0)
    teacher = EmaTeacher(student, decay=0.5, agreement_px=1.0)
    # the engine moves the student (to its device); the average follows its network's new tensors
    student.double()
    teacher.network.double()
    with torch.no_grad():
        student.value.fill_(20.0)
    teacher.update()
    assert teacher.network.value.item() == 15.0 and student.value.item() == 20.0
    label = torch.tensor([[[15.5, 17.0, 0.0, 14.0]]])  # agrees, disagrees, no label, agrees at exactly 1 px
    batch = {"left": torch.zeros(2, 3, 1, 4), "right": torch.zeros(2, 3, 1, 4),
             "disparity": torch.cat([label, label]), "pseudo_label": torch.tensor([True, False])}
    target, kept = teacher.agreeing(batch)
    assert target[0].tolist() == [[15.5, 0.0, 0.0, 14.0]]
    assert torch.equal(target[1], label[0])  # a source crop keeps its ground truth
    assert kept.item() == pytest.approx(2 / 3)

    seen = {}

    def loss(net: nn.Module, batch: dict[str, Any]) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        seen["target"] = batch["disparity"]
        return torch.zeros(()), {}

    _, parts = teacher.filtered(loss)(student, batch)
    assert torch.equal(seen["target"], target) and parts["ema_kept"].item() == pytest.approx(2 / 3)
    restored = EmaTeacher(_Constant(0.0), decay=0.5, agreement_px=1.0)
    restored.load_state_dict(teacher.state_dict())
    assert restored.network.value.item() == 15.0
    with pytest.raises(CheckpointError, match="no EMA teacher"):
        restored.load_state_dict(None)


def test_adapt_with_the_ema_teacher_filters_and_resumes_to_the_same_weights(pairs: list, tmp_path: Path) -> None:
    labels = _labels(pairs, tmp_path / "labels")
    schedule = _adapt_schedule(3, 2, 0, ema_agreement_px=4.0, ema_decay=0.5)
    reference = _stereo()
    adapt(reference, None, stereo_dataset(pairs, CROP, augment=True, seed=0, label_paths=labels), schedule, OPTIONS,
          live_dir=tmp_path / "live")
    kept = np.loadtxt(tmp_path / "live" / "plots" / "metrics" / "ema_kept.tsv", skiprows=1, usecols=-1)
    assert len(kept) == 5 and kept.min() < 1 and kept.max() > 0

    ckpt = tmp_path / "resume.pt"
    with pytest.raises(SimulatedCrashError):  # the refinement's first step, after the trunk phase's checkpoint
        adapt(_stereo(), None, _interrupting(pairs, 4, label_paths=labels), schedule, OPTIONS, checkpoint=ckpt)
    resumed = _stereo()
    result = adapt(resumed, None, stereo_dataset(pairs, CROP, augment=True, seed=0, label_paths=labels), schedule,
                   OPTIONS, checkpoint=ckpt)
    assert result.resumed_from == 3 and result.global_step == 5
    assert _same_state(resumed, reference)  # the refinement filtered by the EMA restored from step 3


def test_anchored_loss_is_the_loss_at_the_start_and_adds_the_squared_distance_after() -> None:
    net = nn.Linear(2, 1)
    base = lambda model, batch: (model(batch["x"]).sum(), {})  # noqa: E731
    assert anchored_loss(base, net.parameters(), 0.0) is base
    loss = anchored_loss(base, net.parameters(), 0.5)
    batch = {"x": torch.ones(1, 2)}
    total, parts = loss(net, batch)
    assert torch.allclose(total, base(net, batch)[0]) and float(parts["l2sp"]) == 0.0
    with torch.no_grad():
        net.bias += 2.0
    total, parts = loss(net, batch)
    assert float(parts["l2sp"]) == pytest.approx(4.0)
    assert float(total.detach()) == pytest.approx(float(base(net, batch)[0].detach()) + 2.0)


def test_adapt_rejects_empty_labels_and_a_missing_area_net(pairs: list) -> None:
    with pytest.raises(DatasetError, match="pseudo-label"):
        stereo_dataset([], CROP, augment=True, seed=0, label_paths={})
    with pytest.raises(ConfigError, match="area"):
        adapt(_stereo(), None, stereo_dataset(pairs, CROP, augment=True, seed=0),
              _adapt_schedule(1, 0, 1), OPTIONS)


def test_mono_trains_on_depth_from_disparity(pairs: list) -> None:
    stereo_items = stereo_dataset(pairs, CROP, augment=False, seed=0)
    focal_baseline = {p.pair_id: 80.0 * 0.1 for p in pairs}
    items = DepthTargets(stereo_items, focal_baseline)
    item, source = items[0], stereo_items[0]
    valid = source["disparity"] > 0
    torch.testing.assert_close(item["depth"][valid], 8.0 / source["disparity"][valid])
    torch.manual_seed(2)
    mono = MonoDepthNet(width=0.125, max_depth=10.0)
    before = _snapshot(mono.parameters())
    result = train_mono(mono, items, _mono_schedule(2), OPTIONS)
    assert result.global_step == 2 and all(np.isfinite(result.losses)) and _changed(before, mono.parameters())
    with pytest.raises(DatasetError, match="calibration"):
        DepthTargets(stereo_items, {})[0]
