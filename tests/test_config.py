"""params.yaml validation: one clear error naming the key, before any work starts."""

from __future__ import annotations

import copy
from pathlib import Path

import pytest
import yaml

from ucfnet.config import load_params, params_hash, parse_params
from ucfnet.errors import ConfigError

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
        ("rounds.r2.threshold", 1.5, "area threshold"),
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
