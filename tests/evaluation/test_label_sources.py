"""Label sources side by side: each confidence signal at its own cut and at equal density."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ucfnet.data.classical_stereo import LRCResult
from ucfnet.evaluation.label_sources import PixelSet, best_pixels, compare_sources, pool
from ucfnet.evaluation.report import label_sources_table


def test_best_pixels_keeps_the_lowest_scores_among_valid_ones():
    disparity = np.array([10.0, 20.0, 0.0, 40.0, 50.0], dtype=np.float32)
    score = np.array([0.3, 0.1, 0.0, np.inf, 0.2], dtype=np.float32)
    # 40 % of 5 pixels = 2: the hole (score 0) and the unchecked pixel (inf) can never be kept
    np.testing.assert_array_equal(best_pixels(disparity, score, 0.4), [0, 20, 0, 0, 50])
    # asked for more than there are candidates: every candidate, no more
    np.testing.assert_array_equal(best_pixels(disparity, score, 1.0), [10, 20, 0, 0, 50])


def _pixels() -> PixelSet:
    """Four pixels: the network is right where U_area is low; SGBM is wrong on its surest pixel."""
    truth = np.array([[10.0, 20.0, 30.0, 40.0]], dtype=np.float32)
    network = np.array([[10.0, 20.0, 36.0, 48.0]], dtype=np.float32)
    area = np.array([[0.05, 0.1, 0.6, 0.9]], dtype=np.float32)
    sigma = np.array([[1.0, 3.0, 2.0, 4.0]], dtype=np.float32)
    sgbm = LRCResult(np.array([[15.0, 20.0, 30.0, 0.0]], dtype=np.float32), np.zeros((1, 4), np.float32),
                     np.array([[0.0, 0.5, 2.0, np.inf]], dtype=np.float32))
    round_label = np.array([[10.0, 20.0, 0.0, 0.0]], dtype=np.float32)
    return PixelSet(network, sigma, area, sgbm, round_label, truth)


def test_compare_sources_ranks_each_signal_and_matches_densities():
    figures = compare_sources(pool([_pixels()]))
    own = figures["own_cut"]
    # SGBM's 1 px check keeps 15 (wrong by 5 px) and 20; U_area < 0.2 keeps the network's right 10 and 20
    assert own["sgbm"]["density"] == pytest.approx(0.5) and own["sgbm"]["label_d1_all"] == pytest.approx(50.0)
    assert own["u_area"]["density"] == pytest.approx(0.5) and own["u_area"]["label_d1_all"] == pytest.approx(0.0)
    assert own["round_filter"]["label_d1_all"] == pytest.approx(0.0)
    at_sgbm = figures["at_sgbm_density"]
    assert at_sgbm["density"] == pytest.approx(0.5)
    assert at_sgbm["u_area"]["label_d1_all"] == pytest.approx(0.0)
    # σ's two surest pixels are 10 (right) and 36 (wrong by 6 px, over 5 % of 30)
    assert at_sgbm["u_pixel"]["label_d1_all"] == pytest.approx(50.0)
    assert at_sgbm["sgbm"]["label_d1_all"] == pytest.approx(50.0)


def test_the_network_on_the_filters_pixels_shows_what_the_labels_add_over_the_prediction():
    pixels = _pixels()
    # the filter labels the third pixel with SGBM's 30 (right) where the network says 36 (wrong),
    # and the first with SGBM's 15 (wrong by 5 px) where the network is right
    pixels.round_label = np.array([[15.0, 20.0, 30.0, 0.0]], dtype=np.float32)
    own = compare_sources(pool([pixels]))["own_cut"]
    network = own["network_on_round_filter"]
    assert network["density"] == pytest.approx(own["round_filter"]["density"]) == pytest.approx(0.75)
    assert own["round_filter"]["label_d1_all"] == pytest.approx(100 / 3)
    assert network["label_d1_all"] == pytest.approx(100 / 3)
    assert network["label_epe"] == pytest.approx(2.0) and own["round_filter"]["label_epe"] == pytest.approx(5 / 3)
    # the one pixel left out: the network's 48 against 40, a D1 error
    off = own["network_off_round_filter"]
    assert off["density"] == pytest.approx(0.25) and off["label_d1_all"] == pytest.approx(100.0)
    # labels that are the network's own disparity are exactly as precise as it
    pixels.round_label = np.array([[10.0, 20.0, 36.0, 0.0]], dtype=np.float32)
    own = compare_sources(pool([pixels]))["own_cut"]
    assert own["network_on_round_filter"] == own["round_filter"]


def test_sgbm_never_reaches_beyond_its_coverage():
    pixels = _pixels()
    pixels.round_label = pixels.disparity.copy()  # a filter labelling every pixel
    at_round = compare_sources(pool([pixels]))["at_round_filter_density"]
    assert at_round["density"] == pytest.approx(1.0)
    assert at_round["sgbm"]["density"] == pytest.approx(0.75)  # its hole is never labelled
    assert at_round["u_area"]["density"] == pytest.approx(1.0)


def test_pool_drops_u_area_unless_every_pair_has_it():
    with_area, without = _pixels(), _pixels()
    without.area = None
    figures = compare_sources(pool([with_area, without]))
    assert "u_area" not in figures["own_cut"] and "u_area" not in figures["at_sgbm_density"]
    assert pool([]) is None


def test_label_sources_table_lists_every_source_of_every_round_and_target():
    sources = {"r1": {"synthetic-target": compare_sources(pool([_pixels()]))}}
    table = label_sources_table(sources)
    assert [row[2] for row in table.rows] == ["SGBM (LRC)", "U_area", "U_pixel", "round's filter",
                                             "the network on the filter's pixels",
                                             "the network off the filter's pixels"]
    sgbm_row = table.rows[0]
    assert sgbm_row[:2] == ["r1", "synthetic-target"] and sgbm_row[3] == pytest.approx(50.0)
    assert sgbm_row[4] == pytest.approx(50.0)
    # the round's filter is only shown at its own cut
    assert table.rows[3][5] is None and math.isclose(table.rows[3][4], 0.0)
