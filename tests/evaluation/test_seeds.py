"""Seed tables from `dvc exp show --json`: grouping by variant, mean ± std, and the markdown."""

from __future__ import annotations

import json

import pytest

from ucfnet.cli import main
from ucfnet.errors import InputFileError
from ucfnet.evaluation.seeds import (
    default_variant,
    experiments_from_exp_show,
    per_seed,
    seed_report,
    seeds_payload,
    spreads,
)


def _rev(name: str, seed: int, filt: str, bad2: float, auc: float) -> dict:
    return {"rev": name * 5, "name": name, "data": {
        "params": {"params.yaml": {"data": {"common": {"seed": seed, "num_threads": 1 + seed % 2},
                                            "rounds": {"r1": {"filter": filt}},
                                            "model": {"cascade_planes": [16, 12]}}}},
        "metrics": {
            "metrics/evaluate.json": {"data": {"middlebury-motorcycle": {
                "pretrained": {"bad2": bad2 + 10 + seed},
                "r1": {"bad2": bad2, "d1_all": bad2 - 2, "bad2_on_sgbm_pixels": bad2 / 2},
                "sgbm": {"bad2": 18.5, "d1_all": 17.0}}}},
            "metrics/sparsification.json": {"data": {"middlebury-motorcycle": {"U_area": auc, "U_pixel": 20.0}}},
            "metrics/mono.json": {"data": {"pseudo_label": {"abs_rel": 0.5, "rmse": 1.5}}},
        }}}


def _payload() -> list[dict]:
    experiments = [
        {"name": n, "revs": [_rev(n, s, f, b, a)]}
        for n, s, f, b, a in [("a0", 0, "sgbm", 20.0, 18.0), ("a1", 1, "sgbm", 22.0, 19.0),
                              ("b0", 0, "area", 40.0, 25.0), ("b1", 1, "area", 44.0, 27.0)]
    ]
    experiments.append({"name": "running", "executor": {"state": "running"},
                        "revs": [_rev("running", 2, "sgbm", 99.0, 99.0)]})
    experiments.append({"name": "failed", "executor": {"state": "failed"},
                        "revs": [{**_rev("failed", 3, "sgbm", 99.0, 99.0), "error": {"msg": "failed"}}]})
    workspace = {"rev": "workspace", "data": {}, "experiments": None}
    return [workspace, {"rev": "abc", "data": {}, "experiments": experiments}]


def test_experiments_group_by_every_param_but_the_seed_and_thread_count():
    grouped = spreads(experiments_from_exp_show(_payload()))
    assert set(grouped) == {"rounds.r1.filter=sgbm", "rounds.r1.filter=area"}
    sgbm = grouped["rounds.r1.filter=sgbm"]["eval/middlebury-motorcycle/r1/bad2"]
    assert sgbm.values == [20.0, 22.0] and sgbm.mean == pytest.approx(21.0)
    assert sgbm.std == pytest.approx(2 ** 0.5)  # sample std of 20 and 22
    assert str(grouped["rounds.r1.filter=area"]["auc/middlebury-motorcycle/U_area"]) == "26.00 ± 1.41 (2)"


def test_seed_report_tables_and_cli(tmp_path, capsys):
    report = seed_report(experiments_from_exp_show(_payload()))
    assert "| rounds.r1.filter=sgbm | r1 | 21.00 ± 1.41 (2) |" in report
    assert "| rounds.r1.filter=sgbm | sgbm | 18.50 ± 0.00 (2) |" in report
    assert "10.50 ± 0.71 (2)" in report  # bad-2 on SGBM's pixels
    assert "| rounds.r1.filter=sgbm | pretrained → r1 | -10.50 ± 0.71 (2) |" in report  # paired: 30→20, 33→22
    assert "r1 → r2" not in report  # no round-2 figures, no step
    saved = tmp_path / "exp.json"
    saved.write_text(json.dumps(_payload()))
    out = tmp_path / "seeds.md"
    assert main(["seeds", "--exp-show", str(saved), "--out", str(out)]) == 0
    assert out.read_text() == report


def test_no_finished_experiment_is_one_clear_error(tmp_path, capsys):
    with pytest.raises(InputFileError, match="no finished experiment"):
        seed_report([])
    bad = tmp_path / "exp.json"
    bad.write_text("{not json")
    assert main(["seeds", "--exp-show", str(bad)]) == 2
    assert "exp.json" in capsys.readouterr().err


def test_names_keep_only_the_named_experiments(tmp_path, capsys):
    saved = tmp_path / "exp.json"
    saved.write_text(json.dumps(_payload()))
    assert main(["seeds", "--exp-show", str(saved), "--names", "a0", "b0", "b1"]) == 0
    out = capsys.readouterr().out
    assert "| rounds.r1.filter=sgbm | r1 | 20.00 ± 0.00 (1) |" in out and "a1" not in out.split("\n")[0]
    assert "| rounds.r1.filter=area | r1 | 42.00 ± 2.83 (2) |" in out
    assert main(["seeds", "--exp-show", str(saved), "--names", "a0", "nope"]) == 2
    assert "nope" in capsys.readouterr().err


def test_default_variant_is_the_one_that_ran_params_and_values_pair_by_seed():
    payload = seeds_payload(experiments_from_exp_show(_payload()))
    params = {"common": {"seed": 5, "num_threads": 2}, "rounds": {"r1": {"filter": "area"}},
              "model": {"cascade_planes": [16, 12]}}
    assert default_variant(payload, params) == "rounds.r1.filter=area"
    assert default_variant(payload, {**params, "rounds": {"r1": {"filter": "pixel"}}}) is None
    figure = "eval/middlebury-motorcycle/r1/bad2"
    assert per_seed(payload, "rounds.r1.filter=area", figure) == {0: 40.0, 1: 44.0}
    assert per_seed(payload, "rounds.r1.filter=area", "no/such/figure") == {}


def test_the_comparison_block_pairs_the_default_with_every_other_variant():
    from ucfnet.evaluation.results_tables import Sources, auc_table, comparison_table

    payload = seeds_payload(experiments_from_exp_show(_payload()))
    params = {"common": {"seed": 0, "num_threads": 2}, "model": {"cascade_planes": [16, 12]},
              "rounds": {"r1": {"filter": "sgbm"}}}
    evaluate = {"middlebury-motorcycle": {"pretrained": {"bad2": 30.0}, "r1": {"bad2": 20.0}}}
    sources = Sources(evaluate=evaluate, iterate={"final_round": "r1"},
                      sparsification={"middlebury-motorcycle": {"U_area": 18.0, "U_pixel": 20.0, "LRC": 25.0}},
                      mono={}, seeds=payload, params=params, weights=None)
    table = comparison_table(sources)
    # the default (sgbm) against area: 20 − 40 and 22 − 44, paired per seed
    assert "| final model, motorcycle (real) bad-2 | r1 `area` | 21.00 ± 1.41 % | 42.00 ± 2.83 % |" \
           " -21.00 ± 1.41 (2 seeds) |" in table
    # no LRC AUC in these seeds: the ordering cannot be checked
    assert auc_table(sources).splitlines()[-1].endswith("| — |")


def test_keep_adds_new_seeds_to_a_committed_file_whose_experiments_are_gone(tmp_path, capsys):
    """metrics/seeds.json outlives the DVC experiments it came from (a fresh clone has none): --keep reads
    them back, figures and all (a file without per-experiment figures too), beside the new ones."""
    everything = seeds_payload(experiments_from_exp_show(_payload()))
    first = tmp_path / "seeds.json"
    first.write_text(json.dumps(seeds_payload([e for e in experiments_from_exp_show(_payload())
                                               if e.name in ("a0", "a1", "b0")])))
    only_b1 = [{"rev": "abc", "data": {}, "experiments": [e for e in _payload()[1]["experiments"]
                                                          if e["name"] == "b1"]}]
    saved = tmp_path / "exp.json"
    saved.write_text(json.dumps(only_b1))
    merged = tmp_path / "merged.json"
    assert main(["seeds", "--exp-show", str(saved), "--keep", str(first), "--json", str(merged)]) == 0
    assert json.loads(merged.read_text())["variants"] == everything["variants"]
    old_style = json.loads(first.read_text())
    for entry in old_style["experiments"]:
        del entry["figures"]
    first.write_text(json.dumps(old_style))
    assert main(["seeds", "--exp-show", str(saved), "--keep", str(first), "--json", str(merged)]) == 0
    assert json.loads(merged.read_text())["variants"] == everything["variants"]
    first.write_text("[1, 2]")
    assert main(["seeds", "--exp-show", str(saved), "--keep", str(first)]) == 2
    assert "--keep" in capsys.readouterr().err
