"""The classical proxy filters beside the paper's: sgbm (SGBM-LRC) and sgbm_area (agreement or U_area)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from ucfnet.config import SgbmParams
from ucfnet.data.classical_stereo import LRCResult
from ucfnet.data.formats import read_kitti_disparity, write_image
from ucfnet.data.pairs import StereoPair
from ucfnet.errors import ConfigError
from ucfnet.inference.store import PREDICTION_SCHEMA, PREDICTIONS_TABLE, Prediction, save_prediction
from ucfnet.io.tables import write_rows
from ucfnet.pseudo_labels.filters import filter_mask, label_from_prediction
from ucfnet.pseudo_labels.store import write_round_labels


def _prediction() -> Prediction:
    disparity = np.array([[10.0, 20.0, 30.0], [5.0, 0.0, 7.0]], dtype=np.float32)
    sigma = np.ones_like(disparity)
    area = np.array([[0.9, 0.9, 0.1], [0.9, 0.1, 0.9]], dtype=np.float32)
    return Prediction(disparity, sigma, area)


def _sgbm() -> LRCResult:
    disparity = np.array([[10.5, 23.0, 0.0], [5.0, 3.0, 7.9]], dtype=np.float32)
    discrepancy = np.array([[0.0, 0.5, np.inf], [2.0, 0.0, 1.0]], dtype=np.float32)
    return LRCResult(disparity, disparity, discrepancy)


def test_sgbm_filter_keeps_sgbm_disparity_that_passes_its_left_right_check():
    np.testing.assert_array_equal(filter_mask(_prediction(), "sgbm", 1.0, _sgbm()),
                                  [[True, True, False], [False, True, True]])
    label = label_from_prediction(_prediction(), "sgbm", 1.0, _sgbm())
    np.testing.assert_allclose(label, [[10.5, 23.0, 0.0], [0.0, 3.0, 7.9]])  # SGBM's values, not the net's


def test_sgbm_area_keeps_agreement_or_low_area_uncertainty_with_the_network_disparity():
    mask = filter_mask(_prediction(), "sgbm_area", 0.2, _sgbm())
    # (0,0): LRC ok, |10 − 10.5| ≤ 1; (0,1): LRC ok but 3 px apart; (0,2): U_area 0.1; (1,0): LRC fails;
    # (1,1): U_area 0.1 but the network has no disparity; (1,2): LRC ok, 0.9 px apart
    np.testing.assert_array_equal(mask, [[True, False, True], [False, False, True]])
    label = label_from_prediction(_prediction(), "sgbm_area", 0.2, _sgbm())
    np.testing.assert_array_equal(label, [[10.0, 0.0, 30.0], [0.0, 0.0, 7.0]])


def test_proxy_filters_need_the_sgbm_result():
    with pytest.raises(ConfigError, match="SGBM"):
        filter_mask(_prediction(), "sgbm", 1.0)
    with pytest.raises(ConfigError, match="area"):
        filter_mask(Prediction(_prediction().disparity, _prediction().sigma, None), "sgbm_area", 0.2, _sgbm())


def test_round_labels_with_the_sgbm_filter_match_opencv_on_a_real_texture(tmp_path: Path):
    rng = np.random.default_rng(0)
    texture = rng.random((48, 120, 3)).astype(np.float32)
    shift = 6  # left(x) = right(x − 6): a fronto-parallel plane at disparity 6
    left, right = texture[:, 16:112], texture[:, 16 + shift: 112 + shift]
    write_image(tmp_path / "im0.png", left)
    write_image(tmp_path / "im1.png", right)
    pair = StereoPair("p0", "test", "target", "train", tmp_path / "im0.png", tmp_path / "im1.png", None, None,
                      *left.shape[:2])
    store = tmp_path / "predictions"
    store.mkdir()
    prediction = Prediction(np.full(left.shape[:2], shift, np.float32), np.ones(left.shape[:2], np.float32),
                            np.full(left.shape[:2], 0.9, np.float32))
    save_prediction(store / "p0.npz", prediction)
    write_rows([{"pair_id": "p0", "npz": "p0.npz", "height": 48, "width": 96, "sigma_mean": 1.0,
                 "sigma_median": 1.0, "area_mean": 0.9, "seconds": 0.0, "model_sha256": "test", "precision": "fp32"}],
               PREDICTION_SCHEMA, store / PREDICTIONS_TABLE)
    table = write_round_labels(store, [pair], tmp_path / "labels", method="sgbm", threshold=1.0, round_name="r1",
                               model_checksum="x", params_hash="y", sgbm=SgbmParams(num_disparities=16))
    label = read_kitti_disparity(tmp_path / "labels" / "p0.png")
    kept = label > 0
    assert table["density"].iloc[0] > 0.3  # a textured pair passes (the left num_disparities columns cannot)
    assert np.abs(label[kept] - shift).max() <= 1.0  # SGBM finds the true shift where it keeps a pixel
    with pytest.raises(ConfigError, match="num_disparities"):
        write_round_labels(store, [pair], tmp_path / "labels2", method="sgbm", threshold=1.0, round_name="r1",
                           model_checksum="x", params_hash="y", sgbm=SgbmParams(num_disparities=96))
