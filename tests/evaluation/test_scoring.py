"""Evaluating checkpoints against ground truth, and the evaluate stage's engine."""

from __future__ import annotations

import json
import re
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import pytest
import torch
from torch import nn

from ucfnet.data.formats import read_disparity, read_image, write_image, write_occlusion_mask, write_pfm
from ucfnet.data.specs import resolve_dataset
from ucfnet.errors import CheckpointError, ConfigError, DatasetError, InputFileError
from ucfnet.evaluation.engine import run_evaluation
from ucfnet.evaluation.inputs import EvaluationInputs, RoundInputs, SparsificationSettings
from ucfnet.evaluation.scoring import evaluate_checkpoint, evaluate_pairs, format_metrics_table
from ucfnet.inference.predictor import predict_pair, predict_pairs
from ucfnet.io.checkpoints import Checkpoint, load_checkpoint, save_checkpoint
from ucfnet.metrics import ErrorCounts, error_counts
from ucfnet.models.area.network import AreaUncertaintyNet
from ucfnet.models.stereo.network import UCFNet
from ucfnet.pseudo_labels.store import write_round_labels

H, W = 32, 64
SHIFT = 4.0


def _scene(folder: Path, seed: int, gt: bool = True, occluded_columns: int = 0) -> None:
    """A textured pair whose right view is the left shifted by SHIFT pixels (GT = SHIFT)."""
    rng = np.random.default_rng(seed)
    texture = rng.random((H, W + 8, 3)).astype(np.float32)
    left = texture[:, 8:]
    right = texture[:, 8 - int(SHIFT): W + 8 - int(SHIFT)]
    folder.mkdir(parents=True)
    write_image(folder / "im0.png", left)
    write_image(folder / "im1.png", right)
    if gt:
        disparity = np.full((H, W), SHIFT, np.float32)
        disparity[0, :] = np.inf  # invalid row: must not count
        write_pfm(folder / "disp0GT.pfm", disparity)
        nonoccluded = np.ones((H, W), bool)
        if occluded_columns:
            nonoccluded[:, W - occluded_columns:] = False
        write_occlusion_mask(folder / "mask0nocc.png", nonoccluded)


@pytest.fixture
def middlebury(tmp_path: Path) -> str:
    for i in range(2):
        _scene(tmp_path / "mb" / f"scene{i}", seed=i, occluded_columns=W // 2)
    return f"middlebury:{tmp_path / 'mb'}"


class _HalfWrong(nn.Module):
    """Predicts the GT on the left half and GT + 5 px on the right half; σ grows with the error."""

    def forward(self, left: torch.Tensor, right: torch.Tensor) -> dict[str, torch.Tensor]:
        b, _, h, w = left.shape
        disparity = torch.full((b, h, w), SHIFT)
        disparity[..., w // 2:] += 5.0
        sigma = torch.where(disparity > SHIFT, 2.0, 0.1)
        return {"disparity": disparity, "uncertainty": sigma}


def _fake_checkpoint() -> Checkpoint:
    return Checkpoint(stereo=_HalfWrong(), path=Path("fake.pt"))


def _tiny_checkpoint(path: Path, seed: int) -> Path:
    torch.manual_seed(seed)
    stereo = UCFNet(max_disp=32, width=0.25)
    area = AreaUncertaintyNet(width=0.25)
    return save_checkpoint(path, stereo=stereo, area=area, meta={"stage": "test"})


def test_pooled_metrics_of_a_known_prediction(middlebury: str, tmp_path: Path):
    pairs = resolve_dataset(middlebury, tmp_path)
    result = evaluate_pairs(_fake_checkpoint(), pairs, torch.device("cpu"), middlebury)
    # Half the valid pixels (row 0 is invalid) are 5 px off: D1 (5 > 3 and > 5 % of 4) and bad-k.
    assert result.n_pairs == 2
    assert result.counts.n_pixels == 2 * (H - 1) * W
    assert result.d1_all == pytest.approx(50.0)
    assert (result.bad1, result.bad2, result.bad3) == pytest.approx((50.0, 50.0, 50.0))
    assert result.epe == pytest.approx(2.5)
    assert result.headline_metric == "bad2" and result.headline == pytest.approx(50.0)
    assert [row["d1_all"] for row in result.pairs] == pytest.approx([50.0, 50.0])


def test_non_occluded_uses_the_dataset_mask(middlebury: str, tmp_path: Path):
    pairs = resolve_dataset(middlebury, tmp_path)
    result = evaluate_pairs(_fake_checkpoint(), pairs, torch.device("cpu"), middlebury, non_occluded=True)
    # The wrong right half is exactly the occluded half of the mask.
    assert result.d1_all == 0.0 and result.epe == 0.0
    assert result.counts.n_pixels == 2 * (H - 1) * (W // 2)


def test_non_occluded_without_a_mask_is_a_clear_error(tmp_path: Path):
    _scene(tmp_path / "mb" / "a", seed=0)
    (tmp_path / "mb" / "a" / "mask0nocc.png").unlink()
    spec = f"middlebury:{tmp_path / 'mb'}"
    with pytest.raises(DatasetError, match="non-occlusion mask"):
        evaluate_pairs(_fake_checkpoint(), resolve_dataset(spec, tmp_path), torch.device("cpu"), spec, True)


@pytest.mark.parametrize("exclude", [False, True], ids=["every-valid-pixel", "below-max-disp"])
def test_evaluate_checkpoint_matches_a_direct_computation(middlebury: str, tmp_path: Path, exclude: bool):
    ckpt = _tiny_checkpoint(tmp_path / "model.pt", seed=0)
    result = evaluate_checkpoint(ckpt, middlebury, tmp_path, "cpu", exclude_beyond_max_disp=exclude)
    checkpoint = load_checkpoint(ckpt)
    max_disp = 32 if exclude else None  # by default every valid ground-truth pixel counts, as benchmarks do
    total = ErrorCounts()
    for pair in resolve_dataset(middlebury, tmp_path):
        prediction = predict_pair(checkpoint, read_image(pair.left), read_image(pair.right))
        total = total.add(error_counts(prediction.disparity, read_disparity(pair.disparity), max_disp=max_disp))
    expected = total.as_metrics()
    for key in ("epe", "d1_all", "bad1", "bad2", "bad3"):
        assert getattr(result, key) == pytest.approx(expected[key], rel=1e-5)
    assert 100 >= result.bad1 >= result.bad2 >= result.bad3 >= 0
    assert result.max_disp == max_disp
    assert result.protocol == ("all valid ground truth below 32 px" if exclude else "all valid ground truth")


def test_ground_truth_beyond_the_network_range_counts_unless_excluded(tmp_path: Path):
    folder = tmp_path / "mb" / "far"
    _scene(folder, seed=3)
    gt = np.full((H, W), SHIFT, np.float32)
    gt[H // 2:, :] = 40.0  # a near floor: beyond the network's max_disp of 32
    write_pfm(folder / "disp0GT.pfm", gt)
    stereo = _HalfWrong()
    stereo.config = {"max_disp": 32}
    checkpoint = Checkpoint(stereo=stereo, path=Path("fake.pt"))
    spec = f"middlebury:{tmp_path / 'mb'}"
    pairs = resolve_dataset(spec, tmp_path)
    every = evaluate_pairs(checkpoint, pairs, torch.device("cpu"), spec)
    inside = evaluate_pairs(checkpoint, pairs, torch.device("cpu"), spec, exclude_beyond_max_disp=True)
    assert every.counts.n_pixels == H * W and inside.counts.n_pixels == H * W // 2
    assert every.bad2 == pytest.approx(75.0)  # the unreachable half counts as errors, as on a benchmark
    assert inside.bad2 == pytest.approx(50.0)
    assert every.to_dict()["protocol"] == "all valid ground truth"


def test_json_has_the_promised_keys_and_is_strict(middlebury: str, tmp_path: Path):
    result = evaluate_pairs(_fake_checkpoint(), resolve_dataset(middlebury, tmp_path), torch.device("cpu"),
                            middlebury)
    path = result.to_json(tmp_path / "out" / "eval.json")

    def reject(constant: str) -> None:
        raise AssertionError(f"non-standard JSON constant {constant}")

    payload = json.loads(path.read_text(), parse_constant=reject)
    assert {"epe", "d1_all", "bad1", "bad2", "bad3", "n_pairs"} <= payload.keys()
    assert payload["n_pairs"] == 2 and payload["d1_all"] == pytest.approx(50.0)
    assert payload["headline_metric"] == "bad2"
    assert len(payload["pairs"]) == 2 and payload["pairs"][0]["n_pixels"] == (H - 1) * W
    table = format_metrics_table(result)
    assert "bad-2.0 (%)" in table and "50.000" in table and middlebury in table


def test_dataset_without_ground_truth_is_a_dataset_error(tmp_path: Path):
    _scene(tmp_path / "nogt" / "a", seed=0, gt=False)
    ckpt = _tiny_checkpoint(tmp_path / "model.pt", seed=0)
    with pytest.raises(DatasetError, match="no ground-truth disparity"):
        evaluate_checkpoint(ckpt, f"middlebury:{tmp_path / 'nogt'}", tmp_path, "cpu")


def test_inputs_are_validated(tmp_path: Path):
    with pytest.raises(ConfigError, match="no models"):
        EvaluationInputs(models={}, targets=[("a", "middlebury:x")], data_root=tmp_path)
    with pytest.raises(ConfigError, match="repeat"):
        EvaluationInputs(models={"m": tmp_path}, targets=[("a", "x"), ("a", "y")], data_root=tmp_path)


def _image_links(report: str) -> list[str]:
    return re.findall(r"!\[[^\]]*\]\(([^)]+)\)", report)


def _table_first_column(report: str, heading: str) -> list[str]:
    section = report.split(f"## {heading}\n", 1)[1].split("\n## ", 1)[0]
    rows = [line for line in section.splitlines() if line.startswith("|")][2:]
    return [row.split("|")[1].strip() for row in rows]


def test_run_evaluation_writes_metrics_plots_figures_and_report(middlebury: str, tmp_path: Path):
    pretrained = _tiny_checkpoint(tmp_path / "pre.pt", seed=0)
    adapted = _tiny_checkpoint(tmp_path / "r1.pt", seed=1)
    pairs = resolve_dataset(middlebury, tmp_path)
    predictions = tmp_path / "rounds" / "r1" / "predictions"
    predict_pairs(load_checkpoint(pretrained), pairs, predictions, "cpu")
    labels = tmp_path / "rounds" / "r1" / "labels"
    write_round_labels(predictions, pairs, labels, method="pixel", threshold=1e6, round_name="r1",
                       model_checksum="x", params_hash="y")
    mono = tmp_path / "mono.json"
    mono.write_text(json.dumps({"abs_rel": 0.1, "sq_rel": 0.5, "rmse": 3.0, "rmse_log": 0.2,
                                "a1": 0.9, "a2": 0.95, "a3": 0.99}))
    config = EvaluationInputs(
        models={"pretrained": pretrained, "round r1": adapted},
        targets=[("mb", middlebury)],
        data_root=tmp_path,
        device="cpu",
        rounds=[("r1", labels / "labels.parquet", predictions)],
        mono_metrics_path=mono,
        sparsification=SparsificationSettings(sgbm_num_disparities=16),
    )
    out = tmp_path / "evaluate"
    summary = run_evaluation(config, out)

    metrics = json.loads((out / "metrics.json").read_text())
    assert list(metrics) == ["mb"] and list(metrics["mb"]) == ["pretrained", "round r1", "sgbm"]
    assert metrics["mb"]["pretrained"]["n_pairs"] == 2
    # The teacher's row: dense (holes are errors) and its density; every model also on SGBM's pixels.
    sgbm = metrics["mb"]["sgbm"]
    assert sgbm["n_pairs"] == 2 and 0 < sgbm["density"] <= 100
    assert sgbm["n_pixels"] == metrics["mb"]["pretrained"]["n_pixels"]
    for model in ("pretrained", "round r1"):
        assert 0 <= metrics["mb"][model]["bad2_on_sgbm_pixels"] <= 100
    assert metrics == json.loads(json.dumps(summary["metrics"]))

    curves = pd.read_csv(out / "plots" / "sparsification_mb.csv")
    assert list(curves.columns) == ["fraction_removed", "u_pixel", "u_pixel_final_stage", "u_pixel_cascade",
                                    "u_area", "lrc", "sgbm_lrc", "oracle"]
    # u_pixel is the checkpoint's read-out (final_stage), so only the other read-out has a column of its own
    assert curves["u_pixel_final_stage"].isna().all() and curves["u_pixel_cascade"].notna().all()
    assert len(curves) == 20 and curves["fraction_removed"].iloc[1] == pytest.approx(0.05)
    aucs = json.loads((out / "sparsification.json").read_text())["mb"]
    # The oracle ranks by the true error, so no uncertainty can beat it.
    for source in ("U_pixel", "U_pixel (cascade)", "U_area", "LRC"):
        assert aucs["oracle"] <= aucs[source] + 1e-9
    rounds = pd.read_csv(out / "plots" / "rounds.csv")
    assert list(rounds["model"]) == ["pretrained", "round r1"] and list(rounds["round_index"]) == [0, 1]
    assert rounds["mb"].iloc[1] == pytest.approx(metrics["mb"]["round r1"]["d1_all"])

    report = (out / "report" / "report.md").read_text()
    assert summary["report"] == out / "report" / "report.md"
    links = _image_links(report)
    assert len(links) == 3
    for link in links:
        assert not Path(link).is_absolute()
        png = out / "report" / link
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert png.stat().st_size > 5_000
        image = cv2.imread(str(png))
        assert image is not None and min(image.shape[:2]) > 100
    assert _table_first_column(report, "Cross-domain and adaptation evaluation") == ["pretrained", "round r1", "sgbm"]
    assert _table_first_column(report, "Pseudo-labels per round") == ["r1"]
    assert _table_first_column(report, "Metrics per round") == ["0", "1"]
    assert _table_first_column(report, "Sparsification AUC") == ["mb"]
    assert _table_first_column(report, "Monocular depth (trained on pseudo-labels)") == ["mono"]
    # A threshold no σ reaches keeps every pixel: the labels are the pretrained prediction itself.
    label_row = report.split("## Pseudo-labels per round\n", 1)[1].splitlines()[3]
    cells = [c.strip() for c in label_row.split("|")[1:-1]]
    assert cells[1] == "pixel" and float(cells[5]) == pytest.approx(100.0) and float(cells[6]) == pytest.approx(100.0)
    assert float(cells[3]) == pytest.approx(metrics["mb"]["pretrained"]["d1_all"], abs=0.01)
    # The threshold grid: the configured read-out (final_stage) on the paper's t, the cascade sum on its own.
    grid = report.split("## Pseudo-label threshold grid (pretrained)\n", 1)[1].split("\n## ", 1)[0]
    grid_rows = [[c.strip() for c in line.split("|")[1:-1]] for line in grid.splitlines() if line.startswith("|")][2:]
    thresholds = {}
    for row in grid_rows:
        thresholds.setdefault(row[1], []).append(float(row[2]))
    assert thresholds["pixel"] == [0.7, 0.8, 0.9, 1.0]
    assert thresholds["pixel (cascade)"] == [2.0, 3.0, 4.0, 5.0, 6.0]
    assert list(thresholds) == ["pixel", "pixel (cascade)", "area", "sgbm", "sgbm_area"]


def test_run_evaluation_checks_its_inputs_before_predicting(tmp_path: Path):
    _scene(tmp_path / "nogt" / "a", seed=0, gt=False)
    ckpt = _tiny_checkpoint(tmp_path / "m.pt", seed=0)
    spec = f"middlebury:{tmp_path / 'nogt'}"

    def inputs(**kw) -> EvaluationInputs:
        return EvaluationInputs(**{"models": {"m": ckpt}, "targets": [("t", spec)], "data_root": tmp_path,
                                   "device": "cpu", **kw})

    with pytest.raises(DatasetError, match="no ground-truth"):
        run_evaluation(inputs(), tmp_path / "out")
    with pytest.raises(CheckpointError, match=r"missing\.pt"):
        run_evaluation(inputs(models={"m": ckpt, "r1": tmp_path / "missing.pt"}), tmp_path / "out")
    with pytest.raises(InputFileError, match="pseudo-label table"):
        run_evaluation(inputs(rounds=[RoundInputs("r1", tmp_path / "none.parquet")]), tmp_path / "out")
    assert not (tmp_path / "out").exists()
