"""Which pairs and labels each monocular network trains on, the paper's "_full" sets included."""

from __future__ import annotations

from pathlib import Path

import pytest

from ucfnet.data.pairs import StereoPair
from ucfnet.errors import DatasetError
from ucfnet.mono.experiment import supervision_plan


def _pair(pair_id: str, split: str) -> StereoPair:
    return StereoPair(pair_id=pair_id, dataset="d", domain="d", split=split, left=Path(f"{pair_id}/l.png"),
                      right=Path(f"{pair_id}/r.png"), disparity=None, calib=None, height=4, width=4)


TRAIN = [_pair("a", "train"), _pair("b", "train"), _pair("c", "train")]
TEST = [_pair("t", "test")]
# "b" has no pseudo-label (an empty filtered map); the held-out "t" has both kinds
LABELS = {
    "pseudo_label": {"a": Path("p/a.png"), "c": Path("p/c.png"), "t": Path("p/t.png")},
    "dense": {"a": Path("d/a.png"), "b": Path("d/b.png"), "c": Path("d/c.png"), "t": Path("d/t.png")},
}


def _ids(plan: dict, name: str) -> list[str]:
    return [pair.pair_id for pair in plan[name][0]]


def test_the_first_three_sets_never_see_a_held_out_image() -> None:
    plan = supervision_plan(TRAIN, LABELS, compare=True, transductive=True, all_pairs=TRAIN + TEST)
    assert list(plan) == ["pseudo_label", "ground_truth", "dense", "pseudo_label_full", "dense_full"]
    assert _ids(plan, "pseudo_label") == ["a", "c"]
    assert set(plan["pseudo_label"][1]) == {"a", "c"}
    assert _ids(plan, "ground_truth") == ["a", "b", "c"] and plan["ground_truth"][1] is None
    assert _ids(plan, "dense") == ["a", "b", "c"] and "t" not in plan["dense"][1]
    assert _ids(plan, "pseudo_label_full") == ["a", "c", "t"]
    assert _ids(plan, "dense_full") == ["a", "b", "c", "t"]


def test_transductive_off_or_compare_off_trains_fewer_sets() -> None:
    assert list(supervision_plan(TRAIN, LABELS, compare=True, transductive=False)) == [
        "pseudo_label", "ground_truth", "dense"]
    assert list(supervision_plan(TRAIN, LABELS, compare=False, transductive=True, all_pairs=TRAIN + TEST)) == [
        "pseudo_label", "pseudo_label_full"]
    with pytest.raises(DatasetError, match="pseudo_label_full"):
        supervision_plan(TRAIN, LABELS, compare=False, transductive=True)
