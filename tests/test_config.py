"""params.yaml validation: one clear error naming the key, before any work starts."""

from __future__ import annotations

import copy
import typing
from pathlib import Path

import pytest
import yaml

from ucfnet.config import ModelParams, RoundParams, load_params, params_hash, parse_params
from ucfnet.errors import ConfigError
from ucfnet.models.stereo.network import TRUNK_PARTS
from ucfnet.models.stereo.uncertainty import PIXEL_UNCERTAINTIES

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def default_params() -> dict:
    return yaml.safe_load((ROOT / "params.yaml").read_text())


def test_shipped_profiles_validate() -> None:
    for path in [ROOT / "params.yaml", *sorted((ROOT / "params").glob("*.yaml"))]:
        params = load_params(path)
        assert params.round_names == sorted(params.rounds, key=lambda n: int(n[1:]))
        assert params.model.max_disp % 32 == 0


def _mutated(params: dict, dotted: str, value: object) -> dict:
    data = copy.deepcopy(params)
    *parents, leaf = dotted.split(".")
    node = data
    for key in parents:
        node = node[key]
    node[leaf] = value
    return data


@pytest.mark.parametrize(
    ("key", "value", "message"),
    [
        ("pretrain.lr", -0.1, "pretrain.lr"),
        ("pretrain.relu_epochs", -1, "pretrain.relu_epochs"),
        ("pretrain.lr", "fast", "pretrain.lr"),
        ("model.max_disp", 100, "multiple of 32"),
        ("rounds.r1.threshold", -0.2, "rounds.r1.threshold"),
        ("rounds.r1.filter", "magic", "rounds.r1.filter"),
        ("common.device", "tpu", "common.device"),
        ("prepare.source.n_pairs", 2.5, "prepare.source.n_pairs"),
    ],
)
def test_bad_values_name_the_key(default_params: dict, key: str, value: object, message: str) -> None:
    with pytest.raises(ConfigError, match=message.replace(".", r"\.")):
        parse_params(_mutated(default_params, key, value))


def test_unknown_key_is_named(default_params: dict) -> None:
    data = copy.deepcopy(default_params)
    data["pretrain"]["learning_rate"] = 0.1
    with pytest.raises(ConfigError, match=r"unknown key 'pretrain\.learning_rate'"):
        parse_params(data)


def test_rounds_must_be_consecutive(default_params: dict) -> None:
    data = copy.deepcopy(default_params)
    data["rounds"]["r4"] = data["rounds"].pop("r2")
    with pytest.raises(ConfigError, match="consecutively"):
        parse_params(data)


def test_scientific_notation_reads_as_float(tmp_path: Path) -> None:
    text = (ROOT / "params.yaml").read_text().replace("lr: 0.001", "lr: 1e-3", 1)
    path = tmp_path / "params.yaml"
    path.write_text(text)
    assert load_params(path).pretrain.lr == pytest.approx(1e-3)


def test_missing_file_and_bad_yaml(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="does not exist"):
        load_params(tmp_path / "nope.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("pretrain: [unclosed\n")
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_params(bad)


def test_params_hash_is_stable_and_sensitive(default_params: dict) -> None:
    first = parse_params(default_params)
    again = parse_params(copy.deepcopy(default_params))
    changed = parse_params(_mutated(default_params, "rounds.r1.threshold", 0.3))
    assert params_hash(first.rounds["r1"]) == params_hash(again.rounds["r1"])
    assert params_hash(first.rounds["r1"]) != params_hash(changed.rounds["r1"])


@pytest.mark.parametrize(
    ("key", "value", "message"),
    [
        ("sgbm.num_disparities", 60, "multiple of 16"),
        ("sgbm.block_size", 4, "odd"),
        ("rounds.r1.filter", "lrc", "rounds.r1.filter"),
        ("pretrain.mish_milestones", [0.9, 0.5], "milestones must increase"),
        ("rounds.r1.source_fraction", 0.95, "rounds.r1.source_fraction"),
        ("rounds.r2.l2sp", -1.0, "rounds.r2.l2sp"),
        ("rounds.r1.batch_norm", "eval", "rounds.r1.batch_norm"),
        ("rounds.r2.trunk", "heads", "rounds.r2.trunk"),
        ("rounds.r1.ema_agreement_px", 0.0, "rounds.r1.ema_agreement_px"),
        ("rounds.r2.ema_decay", 1.0, "rounds.r2.ema_decay"),
    ],
)
def test_proxy_and_schedule_keys_are_checked(default_params: dict, key: str, value: object, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        parse_params(_mutated(default_params, key, value))


@pytest.mark.parametrize("label_filter", ["area", "sgbm_area"])
def test_a_filter_on_u_area_refuses_a_threshold_above_one(default_params: dict, label_filter: str) -> None:
    data = _mutated(default_params, "rounds.r2.filter", label_filter)
    with pytest.raises(ConfigError, match="area threshold"):
        parse_params(_mutated(data, "rounds.r2.threshold", 1.5))
    parse_params(_mutated(data, "rounds.r2.threshold", 0.4))


def test_rounds_name_the_predicting_and_the_starting_model(default_params: dict) -> None:
    data = copy.deepcopy(default_params)
    del data["rounds"]["r2"]["init_model"]
    with pytest.raises(ConfigError, match=r"missing key 'rounds\.r2\.init_model'"):
        parse_params(data)
    paper = load_params(ROOT / "params" / "paper.yaml")
    # the paper's iteration study: round 2 fine-tunes the pre-trained model on round 1's labels
    assert paper.rounds["r2"].predict_model == "runs/rounds/r1/model.pt"
    assert paper.rounds["r2"].init_model == paper.rounds["r1"].init_model == "runs/area_net/model.pt"
    assert paper.rounds["r1"].filter == "area" and paper.rounds["r1"].threshold == 0.2
    assert paper.area_net.batch_size == paper.rounds["r1"].batch_size == 16


def test_batch_size_is_global_under_torchrun(monkeypatch: pytest.MonkeyPatch) -> None:
    from ucfnet.config import CommonParams
    from ucfnet.training.schedules import LoopOptions

    monkeypatch.setenv("WORLD_SIZE", "4")
    assert LoopOptions.from_params(CommonParams(), 16).batch_size == 4
    with pytest.raises(ConfigError, match="not divisible"):
        LoopOptions.from_params(CommonParams(), 6)
    monkeypatch.delenv("WORLD_SIZE")
    assert LoopOptions.from_params(CommonParams(), 6).batch_size == 6


def test_paper_schedule_halves_the_lr_of_the_area_net_only() -> None:
    """The paper's "down-scaled by 2 after epochs 10, 12, 14" is stated for the area net's 15 epochs;
    it states no decay for pre-training, so the paper profile's Mish phase keeps its rate."""
    from ucfnet.training.schedules import PretrainSchedule, milestone_steps

    paper = load_params(ROOT / "params" / "paper.yaml")
    schedule = PretrainSchedule.from_params(paper.pretrain, n_items=16, refinement=True)  # one step an epoch
    assert (schedule.relu_steps, schedule.mish_steps) == (20, 15)
    assert schedule.mish_milestones == ()
    assert paper.area_net.epochs == 15
    assert milestone_steps(paper.area_net.epochs, paper.area_net.milestones) == [10, 12, 14]


def test_mono_labels_default_to_the_final_round_and_take_a_filter_with_its_threshold(default_params: dict) -> None:
    params = parse_params(default_params)
    final = params.rounds[params.final_round]
    assert params.mono.label_source(final) == (final.filter, final.threshold, None)
    data = _mutated(_mutated(default_params, "mono.filter", "sgbm_area"), "mono.threshold", 0.2)
    assert parse_params(data).mono.label_source(final) == ("sgbm_area", 0.2, None)
    with pytest.raises(ConfigError, match="go together"):
        parse_params(_mutated(default_params, "mono.filter", "area"))
    with pytest.raises(ConfigError, match="go together"):
        parse_params(_mutated(default_params, "mono.threshold", 0.2))
    with pytest.raises(ConfigError, match="area threshold"):
        parse_params(_mutated(data, "mono.threshold", 1.5))
    with pytest.raises(ConfigError, match=r"mono\.filter"):
        parse_params(_mutated(data, "mono.filter", "median"))


def test_a_rounds_density_takes_a_share_for_the_pixel_or_area_filter_and_mono_follows_it(
        default_params: dict) -> None:
    name = parse_params(default_params).final_round
    data = _mutated(_mutated(default_params, f"rounds.{name}.filter", "pixel"), f"rounds.{name}.density", 0.85)
    params = parse_params(data)
    assert params.mono.label_source(params.rounds[name])[::2] == ("pixel", 0.85)
    with pytest.raises(ConfigError, match="not of 'sgbm_area'"):
        parse_params(_mutated(default_params, f"rounds.{name}.density", 0.85))
    with pytest.raises(ConfigError, match="density"):
        parse_params(_mutated(data, f"rounds.{name}.density", 1.0))


def test_the_sigma_read_outs_params_accept_are_the_networks() -> None:
    # config.py types them without importing torch; the network's tuple is the list of record
    annotation = ModelParams.model_fields["pixel_uncertainty"].annotation
    assert typing.get_args(annotation) == PIXEL_UNCERTAINTIES


def test_the_trunk_parts_a_round_accepts_are_the_networks() -> None:
    assert typing.get_args(RoundParams.model_fields["trunk"].annotation) == TRUNK_PARTS


@pytest.mark.parametrize(("key", "spec"), [("targets", ["synthetic-target", "pairs:cam?scale=2"]),
                                           ("evaluate.targets", ["synthetic-target?zoom=0.5"]),
                                           ("mono.dataset", "synthetic-target?unrectified=maybe")])
def test_a_bad_spec_option_fails_validation_naming_the_key(default_params: dict, key: str, spec: object) -> None:
    with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
        parse_params(_mutated(default_params, key, spec))
    camera = "pairs:data/ingested?scale=0.25&unrectified=keep"
    assert parse_params(_mutated(default_params, "targets", ["synthetic-target", camera])).targets[1] == camera
