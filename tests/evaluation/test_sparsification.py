"""Sparsification curves, oracle, AUC and the threshold sweep."""

from __future__ import annotations

import numpy as np
import pytest

from ucfnet.errors import ConfigError
from ucfnet.evaluation.sparsification import (
    PAPER_SWEEPS,
    PIXEL_SWEEPS,
    oracle_curve,
    pool_pixels,
    sparsification_curve,
    threshold_sweep,
)
from ucfnet.metrics import disparity_metrics
from ucfnet.models.stereo.uncertainty import PIXEL_UNCERTAINTIES


def _scene(seed: int = 0, n: int = 4000) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Constant GT (so D1 and bad-2 rank pixels by |error| alone) and errors of random size."""
    rng = np.random.default_rng(seed)
    gt = np.full(n, 40.0, dtype=np.float32)
    error = np.where(rng.random(n) < 0.3, rng.uniform(3.5, 20, n), rng.uniform(0, 1.5, n)).astype(np.float32)
    pred = gt + error * rng.choice([-1.0, 1.0], n).astype(np.float32)
    return pred.reshape(40, -1), gt.reshape(40, -1), error.reshape(40, -1)


def test_curve_shape_and_first_point_is_the_dense_error():
    pred, gt, error = _scene()
    curve = sparsification_curve(pred, gt, error, metric="bad2")
    np.testing.assert_allclose(curve.fractions, np.arange(20) * 0.05)
    assert curve.values[0] == pytest.approx(disparity_metrics(pred, gt)["bad2"])
    assert list(curve.to_frame().columns) == ["fraction_removed", "fraction_kept", "bad2"]


@pytest.mark.parametrize("metric", ["d1", "bad2"])
def test_a_perfect_uncertainty_gives_the_oracle_curve(metric):
    pred, gt, error = _scene()
    perfect = sparsification_curve(pred, gt, error, metric=metric)
    oracle = oracle_curve(pred, gt, metric=metric)
    np.testing.assert_allclose(perfect.values, oracle.values)
    assert perfect.auc == pytest.approx(oracle.auc)
    # 30 % outliers: once 30 % are removed nothing wrong is left
    assert oracle.values[6:].max() == 0 and oracle.values[0] == pytest.approx(30, abs=3)


def test_random_uncertainty_gives_a_flat_curve():
    pred, gt, _ = _scene(n=20000)
    noise = np.random.default_rng(5).random(pred.shape)
    curve = sparsification_curve(pred, gt, noise, metric="d1")
    assert np.abs(curve.values[:-2] - curve.values[0]).max() < 3.0  # percent points, sampling noise
    assert curve.auc == pytest.approx(curve.values[0] * 0.95, rel=0.05)


def test_auc_orders_oracle_good_random_and_inverted():
    pred, gt, error = _scene()
    rng = np.random.default_rng(1)
    good = error + rng.normal(0, 2.0, error.shape)
    aucs = [sparsification_curve(pred, gt, u, "d1").auc
            for u in (error, good, rng.random(error.shape), -error)]
    assert oracle_curve(pred, gt, metric="d1").auc == pytest.approx(aucs[0])
    assert aucs == sorted(aucs) and len(set(aucs)) == 4


def test_only_valid_ground_truth_counts_and_nan_uncertainty_goes_first():
    pred = np.array([10.0, 10.0, 10.0, 10.0], dtype=np.float32)
    gt = np.array([10.0, 20.0, 0.0, np.inf], dtype=np.float32)
    uncertainty = np.array([0.0, np.nan, 5.0, 5.0], dtype=np.float32)
    curve = sparsification_curve(pred, gt, uncertainty, "bad2", steps=2)
    np.testing.assert_allclose(curve.values, [50.0, 0.0])  # removing 1 of 2 valid px drops the outlier


def test_pooling_concatenates_pixels():
    a, b = _scene(0, 800), _scene(1, 1200)
    pooled = pool_pixels([a[0], b[0]], [a[1], b[1]], [a[2], b[2]])
    assert pooled[0].shape == (2000,)
    concatenated = sparsification_curve(np.concatenate([a[0].ravel(), b[0].ravel()]),
                                        np.concatenate([a[1].ravel(), b[1].ravel()]),
                                        np.concatenate([a[2].ravel(), b[2].ravel()]))
    np.testing.assert_allclose(sparsification_curve(*pooled).values, concatenated.values)
    with pytest.raises(ValueError):
        pool_pixels([a[0]], [a[1], b[1]], [a[2]])


def test_unknown_metric_is_a_config_error():
    pred, gt, error = _scene()
    with pytest.raises(ConfigError, match="'bad5'"):
        sparsification_curve(pred, gt, error, metric="bad5")


def test_threshold_sweep_rows_hand_checked():
    pred = np.array([[10.0, 20.0, 30.0, 0.0]], dtype=np.float32)
    gt = np.array([[10.0, 30.0, 30.0, 5.0]], dtype=np.float32)
    sigma = np.array([[0.5, 0.85, 0.95, 0.1]], dtype=np.float32)
    table = threshold_sweep(pred, gt, sigma, [0.7, 0.9, 1.0])
    assert list(table["threshold"]) == [0.7, 0.9, 1.0]
    np.testing.assert_allclose(table["density"], [0.25, 0.5, 0.75])  # the 0 disparity is never a label
    np.testing.assert_allclose(table["overlap"], [0.25, 0.5, 0.75])
    np.testing.assert_allclose(table["label_d1_all"], [0.0, 50.0, 100 / 3])
    np.testing.assert_allclose(table["label_epe"], [0.0, 5.0, 10 / 3])


def test_every_sigma_read_out_has_a_pixel_grid_and_final_stage_keeps_the_papers():
    assert set(PIXEL_SWEEPS) == set(PIXEL_UNCERTAINTIES)
    assert PIXEL_SWEEPS["final_stage"] == PAPER_SWEEPS["pixel"] == (0.7, 0.8, 0.9, 1.0)
    assert all(list(grid) == sorted(grid) for grid in PIXEL_SWEEPS.values())
