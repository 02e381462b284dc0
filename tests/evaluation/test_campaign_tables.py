"""The campaign's learning curve and the training-step profile as generated tables."""

from __future__ import annotations

import json
from pathlib import Path

from ucfnet.evaluation.campaign_tables import campaign_curve_table, thinned, train_profile_table

ROOT = Path(__file__).resolve().parents[2]


def _line(step: int, bad2: float) -> dict:
    return {"step": step, "wall_s": step * 2.0, "piece": 1 + step // 100, "loss": 1.0 / (1 + step),
            "machine": "m", "ema": {"middlebury-motorcycle": {"bad2": bad2, "epe": 3.0, "d1_all": 9.0}}}


def test_the_curve_keeps_the_first_and_last_checkpoint_and_at_most_sixteen_rows() -> None:
    log = [_line(step, 30.0 - step / 100) for step in range(0, 1000, 10)]
    rows = thinned(log)
    assert len(rows) == 16 and rows[0] is log[0] and rows[-1] is log[-1]
    table = campaign_curve_table(log, "weights/campaign/log.jsonl")
    assert "| 990 | 0.55 | 10 |" in table and "20.10 %" in table and "990 steps in 10 piece(s)" in table
    assert "| — |" in table  # the holdout was not logged: a dash, not a made-up figure


def test_no_log_is_said_so_naming_the_campaign() -> None:
    assert campaign_curve_table(None, "weights/campaign/log.jsonl").startswith("No `weights/campaign/log.jsonl`")
    assert campaign_curve_table([], "weights/campaign-w0.125/log.jsonl").startswith(
        "No `weights/campaign-w0.125/log.jsonl`")


def test_the_students_campaign_has_its_own_curve_in_docs_teacher_md() -> None:
    from ucfnet.evaluation.results_tables import STUDENT_CAMPAIGN_LOG, Sources, render_document

    sources = Sources.load(ROOT)
    block = ("<!-- generated:student-campaign-curve by `ucfnet results`: do not edit -->\n"
             "<!-- /generated:student-campaign-curve -->")
    student = [_line(step, 40.0 - step / 10) for step in (0, 50)]
    rendered = render_document(block, Sources(**{**sources.__dict__, "student_campaign": student}))
    assert "| 50 | 0.03 | 1 |" in rendered and "35.00 %" in rendered and "50 steps in 1 piece(s)" in rendered
    assert STUDENT_CAMPAIGN_LOG in (ROOT / "docs/teacher.md").read_text()


def test_the_committed_profile_gives_every_phase_of_every_setting() -> None:
    profile = json.loads((ROOT / "benchmarks/results/train_profile.json").read_text())
    table = train_profile_table(profile)
    for setting in profile["settings"].values():
        assert f"{setting['crop'][0]}×{setting['crop'][1]}" in table
        assert f"{setting['median_s']['backward']:.3f} s" in table
    assert "phase: data" in table and "profiled: conv 3D backward" in table
