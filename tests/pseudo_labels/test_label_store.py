"""Uncertainty filters and the pseudo-label store (KITTI PNG + Parquet)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import ClassVar

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
import torch
from torch import nn

from ucfnet.data.formats import read_kitti_disparity, write_image, write_pfm
from ucfnet.data.pairs import StereoPair
from ucfnet.errors import ConfigError, InputFileError
from ucfnet.inference.predictor import predict_pairs
from ucfnet.inference.store import Prediction
from ucfnet.io.checkpoints import Checkpoint
from ucfnet.pseudo_labels.filters import density_threshold, filter_mask, label_from_prediction, label_quality
from ucfnet.pseudo_labels.store import (
    KITTI_MAX_DISPARITY,
    LABEL_SCHEMA,
    LABELS_TABLE,
    read_label_table,
    usable_label_paths,
    write_round_labels,
)

H, W = 4, 6


def _prediction(area: bool = True) -> Prediction:
    disparity = np.array([[10.0, 20.0], [0.0, 40.0]], dtype=np.float32)
    sigma = np.array([[0.5, 0.9], [0.1, 0.899]], dtype=np.float32)
    area_map = np.array([[0.19, 0.2], [0.0, 0.5]], dtype=np.float32) if area else None
    return Prediction(disparity, sigma, area_map)


def test_pixel_filter_keeps_sigma_strictly_below_threshold():
    mask = filter_mask(_prediction(), "pixel", 0.9)
    # σ = 0.9 is not < 0.9; the 0 disparity is no label whatever its σ
    np.testing.assert_array_equal(mask, [[True, False], [False, True]])


def test_area_filter_keeps_probability_strictly_below_threshold():
    np.testing.assert_array_equal(filter_mask(_prediction(), "area", 0.2), [[True, False], [False, False]])
    label = label_from_prediction(_prediction(), "area", 0.6)
    assert label.dtype == np.float32
    np.testing.assert_array_equal(label, [[10.0, 20.0], [0.0, 40.0]])


def test_filter_errors_are_clear():
    with pytest.raises(ConfigError, match="'median'"):
        filter_mask(_prediction(), "median", 0.5)
    with pytest.raises(ConfigError, match="area net"):
        filter_mask(_prediction(area=False), "area", 0.2)
    with pytest.raises(ConfigError, match="positive"):
        filter_mask(_prediction(), "pixel", 0.0)


def test_label_quality_against_ground_truth():
    label = np.array([[10.0, 20.0, 0.0, 0.0]], dtype=np.float32)
    gt = np.array([[10.5, 30.0, 7.0, 0.0]], dtype=np.float32)
    quality = label_quality(label, gt)
    assert quality["density"] == 0.5 and quality["n_labelled"] == 2
    assert quality["label_epe"] == pytest.approx(5.25)
    assert quality["label_d1_all"] == pytest.approx(50.0)  # the 10 px error is a D1 outlier
    assert quality["overlap"] == pytest.approx(2 / 3)
    assert math.isnan(label_quality(label, None)["label_d1_all"])


class EncodedStereo(nn.Module):
    """Disparity = 300·red (so some exceed the KITTI range), σ = 2·green."""

    config: ClassVar[dict] = {}

    def forward(self, left: torch.Tensor, right: torch.Tensor) -> dict[str, torch.Tensor]:
        disparity = left[:, 0] * 300
        return {"disparity": disparity, "uncertainty": left[:, 1] * 2, "disparity_unrefined": disparity}


def _encoded_image(disparity: np.ndarray, sigma: np.ndarray) -> np.ndarray:
    return np.stack([disparity / 300, sigma / 2, np.zeros_like(sigma)], axis=-1).astype(np.float32)


def _store(tmp_path: Path) -> tuple[Path, list[StereoPair], dict[str, np.ndarray]]:
    """Three pairs: 'mixed' with GT (one label ≥ 256), 'tunnel' (every σ high), 'nogt' without GT."""
    disparity = np.full((H, W), 30.0)
    disparity[2, :3] = (290.0, 270.0, 100.0)  # two labels beyond the KITTI range
    # quantise to what an 8-bit PNG can carry so expected values are exact
    disparity = np.round(disparity / 300 * 255) / 255 * 300
    sigma = np.full((H, W), 0.4)
    sigma[0, :3] = 1.6
    cases = {"mixed": (disparity, sigma), "tunnel": (disparity, np.full((H, W), 1.8)), "nogt": (disparity, sigma)}
    pairs, truth = [], {}
    for name, (d, s) in cases.items():
        left = tmp_path / f"{name}_l.png"
        write_image(left, _encoded_image(d, s))
        write_image(tmp_path / f"{name}_r.png", np.zeros((H, W, 3), np.float32))
        gt_path = None
        if name != "nogt":
            gt = d + 0.5
            gt[1, 1] = d[1, 1] + 10.0  # one gross error
            gt[3, 5] = np.inf  # one invalid pixel
            gt_path = tmp_path / f"{name}_gt.pfm"
            write_pfm(gt_path, gt)
            truth[name] = gt
        pairs.append(StereoPair(name, "test", "target", "train", left, tmp_path / f"{name}_r.png",
                                gt_path, None, H, W))
    predictions = tmp_path / "predictions"
    predict_pairs(Checkpoint(stereo=EncodedStereo()), pairs, predictions, "cpu")
    return predictions, pairs, {"disparity": disparity.astype(np.float32), "sigma": sigma, "gt": truth["mixed"]}


def _write(predictions: Path, pairs: list[StereoPair], out: Path, threshold: float = 0.9) -> pd.DataFrame:
    return write_round_labels(predictions, pairs, out, method="pixel", threshold=threshold, round_name="r1",
                              model_checksum="abc123", params_hash="p456")


def test_round_labels_png_round_trip_and_table(tmp_path):
    predictions, pairs, truth = _store(tmp_path)
    out = tmp_path / "labels"
    frame = _write(predictions, pairs, out)
    assert pq.read_schema(out / LABELS_TABLE).equals(LABEL_SCHEMA)
    rows = read_label_table(out / LABELS_TABLE).set_index("pair_id")

    stored = read_kitti_disparity(out / "mixed.png")
    kept = truth["sigma"] < 0.9
    expected = np.where(kept, np.minimum(truth["disparity"], KITTI_MAX_DISPARITY), 0)
    np.testing.assert_allclose(stored, expected, atol=1 / 256)
    mixed = rows.loc["mixed"]
    assert mixed["density"] == pytest.approx(kept.mean())
    assert mixed["usable"] and mixed["has_gt"] and mixed["round"] == "r1" and mixed["filter"] == "pixel"
    assert mixed["n_clipped"] == int((kept & (truth["disparity"] >= 256)).sum()) > 0
    assert mixed["uncertainty_kept_mean"] == pytest.approx(0.4, abs=1e-2)
    assert mixed["uncertainty_all_median"] == pytest.approx(0.4, abs=1e-2)
    # outliers: the planted 10 px error and both clipped labels (their GT is far above 256)
    gt = truth["gt"]
    labelled_valid = kept & np.isfinite(gt)
    error = np.abs(expected - gt)[labelled_valid]
    outliers = (error > 3) & (error > 0.05 * gt[labelled_valid])
    assert mixed["n_clipped"] == 2 and outliers.sum() == 3
    assert mixed["overlap"] == pytest.approx(labelled_valid.sum() / (H * W - 1))
    assert mixed["label_d1_all"] == pytest.approx(100.0 * outliers.mean())
    assert mixed["label_epe"] == pytest.approx(error.mean(), abs=1 / 256)
    assert mixed["model_checksum"] == "abc123" and mixed["params_hash"] == "p456"
    assert str(mixed["created"].tz) == "UTC"

    assert math.isnan(rows.loc["nogt", "label_d1_all"]) and math.isnan(rows.loc["nogt", "overlap"])
    assert not rows.loc["nogt", "has_gt"] and rows.loc["nogt", "usable"]
    assert len(frame) == 3


def test_empty_label_is_recorded_but_not_usable(tmp_path):
    predictions, pairs, _ = _store(tmp_path)
    rows = _write(predictions, pairs, tmp_path / "labels").set_index("pair_id")
    tunnel = rows.loc["tunnel"]
    assert tunnel["density"] == 0 and not tunnel["usable"] and tunnel["n_labelled"] == 0
    assert math.isnan(tunnel["uncertainty_kept_mean"]) and math.isnan(tunnel["label_d1_all"])
    assert tunnel["overlap"] == 0
    assert not read_kitti_disparity(tmp_path / "labels" / "tunnel.png").any()
    paths = usable_label_paths(tmp_path / "labels" / LABELS_TABLE)
    assert set(paths) == {"mixed", "nogt"}
    assert paths["mixed"] == tmp_path / "labels" / "mixed.png" and paths["mixed"].is_file()


def test_rerun_replaces_the_round_cleanly(tmp_path):
    predictions, pairs, _ = _store(tmp_path)
    out = tmp_path / "labels"
    _write(predictions, pairs, out)
    (out / "stale.png").write_bytes(b"left over")
    frame = _write(predictions, pairs[:1], out, threshold=2.0)
    assert sorted(p.name for p in out.iterdir()) == [LABELS_TABLE, "mixed.png"]
    assert frame.loc[0, "density"] == 1.0 and frame.loc[0, "threshold"] == 2.0


def test_failed_round_keeps_the_previous_labels(tmp_path):
    predictions, pairs, _ = _store(tmp_path)
    out = tmp_path / "labels"
    _write(predictions, pairs, out)
    before = read_label_table(out)
    unknown = StereoPair("ghost", "test", "target", "train", Path("l"), Path("r"), None, None, H, W)
    with pytest.raises(InputFileError, match="ghost"):
        _write(predictions, [*pairs, unknown], out, threshold=2.0)
    (pairs[0].disparity).write_bytes(b"corrupt")
    with pytest.raises(InputFileError, match=r"mixed_gt\.pfm"):
        _write(predictions, pairs, out, threshold=2.0)
    pd.testing.assert_frame_equal(read_label_table(out), before)


def test_area_filter_on_a_store_without_area_maps_is_an_error(tmp_path):
    predictions, pairs, _ = _store(tmp_path)
    with pytest.raises(ConfigError, match="area"):
        write_round_labels(predictions, pairs, tmp_path / "labels", method="area", threshold=0.2,
                           round_name="r1", model_checksum="c", params_hash="p")


def test_read_label_table_validates_the_schema(tmp_path):
    bad = tmp_path / LABELS_TABLE
    pq.write_table(pa.table({"pair_id": ["a"], "density": ["high"]}), bad)
    with pytest.raises(InputFileError, match=r"density.*string"):
        read_label_table(bad)
    with pytest.raises(InputFileError, match="not found"):
        read_label_table(tmp_path / "nothing.parquet")


def test_a_density_chooses_the_threshold_that_labels_that_share_of_the_pooled_pixels(tmp_path):
    predictions, pairs, _ = _store(tmp_path)
    n_pixels = len(pairs) * H * W  # 72: σ 0.4 on 42 pixels, 1.6 on 6, about 1.8 on the tunnel's 24
    exact = write_round_labels(predictions, pairs, tmp_path / "exact", method="pixel", threshold=0.9, round_name="r1",
                               model_checksum="abc123", params_hash="p456", density=42 / n_pixels)
    assert exact["n_labelled"].sum() == 42 and (exact["threshold"] == exact["threshold"].iloc[0]).all()
    assert 0.39 < exact["threshold"].iloc[0] < 0.41  # just above the σ of 0.4 (as the PNG carries it)
    tied = write_round_labels(predictions, pairs, tmp_path / "tied", method="pixel", threshold=0.9, round_name="r1",
                              model_checksum="abc123", params_hash="p456", density=43 / n_pixels)
    assert tied["n_labelled"].sum() == 48  # the 43rd pixel ties with five more: ties only add labels
    with pytest.raises(ConfigError, match="not of 'sgbm'"):
        write_round_labels(predictions, pairs, tmp_path / "sgbm", method="sgbm", threshold=1.0, round_name="r1",
                           model_checksum="abc123", params_hash="p456", density=0.5)
    assert not (tmp_path / "sgbm").exists()


def test_a_density_beyond_the_valid_pixels_is_one_clear_error():
    disparity = np.array([[1.0, 2.0, 0.0, 4.0]], dtype=np.float32)  # the 0 is no prediction
    uncertainty = np.array([[0.3, np.nan, 0.1, 0.2]], dtype=np.float32)  # the NaN is no uncertainty
    assert density_threshold([(disparity, uncertainty)], 0.5) == pytest.approx(0.3, abs=1e-6)
    assert density_threshold([(disparity, uncertainty)], 0.25) == np.nextafter(np.float32(0.2), np.float32(1))
    with pytest.raises(ConfigError, match=r"density 0\.75 needs 3 of 4 pixels, but only 2"):
        density_threshold([(disparity, uncertainty)], 0.75)
    strided = density_threshold([(np.ones(8, np.float32), np.arange(8, dtype=np.float32))], 0.5, stride=2)
    assert strided == np.nextafter(np.float32(2), np.float32(9))  # pixels 0, 2, 4, 6: two of the four
