"""Report tables (markdown), report.md and the PNG figures."""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from ucfnet.evaluation.figures import Panel, example_grid, rounds_figure, sparsification_figure
from ucfnet.evaluation.report import (
    Figure,
    PseudoLabelRow,
    RoundRow,
    Table,
    auc_ordering_holds,
    cross_domain_table,
    markdown_table,
    mono_table,
    pseudo_label_table,
    round_table,
    sparsification_table,
    write_report,
)
from ucfnet.evaluation.sparsification import sparsification_curve
from ucfnet.headline import headline_metric

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _assert_png(path: Path, min_bytes: int = 5_000) -> np.ndarray:
    assert path.read_bytes()[:8] == PNG_MAGIC
    assert path.stat().st_size > min_bytes
    image = cv2.imread(str(path))
    assert image is not None and min(image.shape[:2]) > 100
    # Not a blank canvas: a real plot has many distinct colours.
    assert len(np.unique(image.reshape(-1, 3), axis=0)) > 20
    return image


def test_headline_metric_per_benchmark():
    assert headline_metric("kitti2015:/data/kitti") == "d1_all"
    assert headline_metric("kitti2012:x") == "d1_all"
    assert headline_metric("middlebury:x") == "bad2"
    assert headline_metric("middlebury-motorcycle") == "bad2"
    assert headline_metric("eth3d:x") == "bad1"
    assert headline_metric("synthetic-target") == "d1_all"


def test_markdown_table_formats_cells():
    table = Table("t", ["Name", "Value", "Flag"], [["a|b", 1.23456, True], [None, float("nan"), 3]])
    text = markdown_table(table)
    lines = text.splitlines()
    assert lines[0] == "| Name | Value | Flag |"
    assert lines[1] == "|:---|---:|---:|"
    assert lines[2] == "| a\\|b | 1.23 | yes |"
    assert lines[3] == "| – | – | 3 |"


def test_cross_domain_table_puts_each_targets_headline_first():
    metrics = {
        "kitti": {"pretrained": {"d1_all": 5.2, "epe": 1.1, "bad2": 9.0}, "adapted": {"d1_all": 3.1, "epe": 0.9,
                                                                                       "bad2": 6.0}},
        "mb": {"pretrained": {"d1_all": 20.0, "epe": 3.0, "bad2": 26.0}},
    }
    table = cross_domain_table(metrics, {"kitti": "d1_all", "mb": "bad2"})
    assert table.columns == ["Model", "kitti D1_all (%)", "kitti EPE (px)", "kitti bad-2.0 (%)",
                             "mb bad-2.0 (%)", "mb D1_all (%)", "mb EPE (px)"]
    assert [row[0] for row in table.rows] == ["pretrained", "adapted"]
    assert table.rows[0][1:] == [5.2, 1.1, 9.0, 26.0, 20.0, 3.0]
    assert table.rows[1][4:] == [None, None, None]  # adapted was not evaluated on mb


def test_pseudo_label_and_round_tables():
    labels = pseudo_label_table([PseudoLabelRow("r1", "area", 0.2, 0.46, 0.5, 45.07, 51.29, 3.64, 200)])
    assert labels.rows == [["r1", "area", 0.2, 0.46, 0.5, 45.07, 51.29, 3.64, 200]]
    rows = [RoundRow(0, "pretrained", metrics={"mb": {"bad2": 26.0, "d1_all": 20.0}}),
            RoundRow(1, "round r1", "area", 0.2, {"mb": {"bad2": 21.0, "d1_all": 15.0}})]
    table = round_table(rows, {"mb": "bad2"})
    assert table.columns == ["Iteration", "Model", "Filter", "Threshold", "mb bad-2.0 (%)", "mb D1_all (%)"]
    assert table.rows[1] == [1, "round r1", "area", 0.2, 21.0, 15.0]


def test_sparsification_table_checks_the_papers_ordering():
    good = {"U_area": 1.0, "U_pixel": 2.0, "LRC": 3.0, "oracle": 0.5}
    assert auc_ordering_holds(good) is True
    assert auc_ordering_holds({**good, "U_area": 2.5}) is False
    assert auc_ordering_holds({"U_pixel": 2.0, "LRC": 3.0}) is None
    table = sparsification_table({"kitti": good})
    assert table.columns == ["Target", "AUC U_area", "AUC U_pixel", "AUC LRC", "AUC oracle",
                             "U_area < U_pixel < LRC"]
    assert table.rows == [["kitti", 1.0, 2.0, 3.0, 0.5, True]]


def test_mono_table_flat_and_nested():
    flat = {"abs_rel": 0.094, "sq_rel": 0.554, "rmse": 3.73, "rmse_log": 0.167, "a1": 0.91, "a2": 0.97,
            "a3": 0.986, "n_images": 5}
    assert mono_table(flat).rows == [["mono", 0.094, 0.554, 3.73, 0.167, 0.91, 0.97, 0.986]]
    nested = mono_table({"pseudo_label": flat, "supervised": {**flat, "abs_rel": 0.08}})
    assert [row[0] for row in nested.rows] == ["pseudo_label", "supervised"]
    assert nested.rows[1][1] == 0.08


def test_write_report_links_figures_relatively(tmp_path: Path):
    out = tmp_path / "report"
    png = example_grid(out / "figures" / "grid.png",
                       [Panel("a", np.random.default_rng(0).random((60, 120, 3)))] * 2)
    path = write_report(out, [Table("Numbers", ["k", "v"], [["x", 1.0]], "a caption")],
                        [Figure("Grid", png, "grid caption")])
    text = path.read_text()
    assert path == out / "report.md"
    assert "![Grid](figures/grid.png)" in text
    assert "## Numbers" in text and "| x | 1.00 |" in text and "*a caption*" in text
    assert "<" not in text.replace("U_area < U_pixel", "")  # plain markdown, no HTML


def test_example_grid_is_a_real_png(tmp_path: Path):
    rng = np.random.default_rng(1)
    panels = [Panel(f"p{i}", (rng.random((48, 96, 3)) * 255).astype(np.uint8)) for i in range(7)]
    image = _assert_png(example_grid(tmp_path / "grid.png", panels, ncols=3, title="example"))
    assert image.shape[0] > image.shape[1] * 0.5  # three rows of wide panels
    with pytest.raises(ValueError):
        example_grid(tmp_path / "empty.png", [])


def test_sparsification_and_rounds_figures(tmp_path: Path):
    rng = np.random.default_rng(2)
    gt = rng.uniform(5, 50, 4000).astype(np.float32)
    error = rng.normal(0, 3, 4000).astype(np.float32)
    pred = gt + error
    curves = {"U_pixel": sparsification_curve(pred, gt, np.abs(error) + rng.random(4000)),
              "random": sparsification_curve(pred, gt, rng.random(4000))}
    assert curves["U_pixel"].auc < curves["random"].auc
    _assert_png(sparsification_figure(tmp_path / "s.png", {"kitti": curves, "mb": curves}))
    _assert_png(rounds_figure(tmp_path / "r.png", ["pretrained", "r1", "r2"],
                              {"kitti D1_all (%)": [5.2, 3.64, 3.14], "mb bad-2.0 (%)": [26.0, None, 20.8]}),
                min_bytes=3_000)
    assert not math.isnan(curves["U_pixel"].auc)


def test_cross_domain_table_shows_the_teacher_row_and_the_score_on_its_pixels():
    metrics = {"mb": {"pretrained": {"d1_all": 20.0, "epe": 3.0, "bad2": 26.0, "bad2_on_sgbm_pixels": 12.0},
                      "sgbm": {"d1_all": 17.0, "epe": 4.0, "bad2": 18.5, "density": 88.0}}}
    table = cross_domain_table(metrics, {"mb": "bad2"})
    assert table.columns[-1] == "mb bad-2.0 on SGBM's pixels (%)"
    assert table.rows == [["pretrained", 26.0, 20.0, 3.0, 12.0], ["sgbm", 18.5, 17.0, 4.0, None]]
