"""Checks on the targets before a round trains: the disparity range against max_disp at the
dataset's scale, and rectification (unrectified pairs leave training unless the spec keeps them)."""

from __future__ import annotations

import dataclasses
import logging
import re
import shutil
from pathlib import Path

import numpy as np
import pytest

from ucfnet.data.formats import read_calib, read_image, write_calib, write_image
from ucfnet.data.specs import scan_dataset
from ucfnet.data.synthetic import generate_synthetic_domain
from ucfnet.errors import DisparityRangeError
from ucfnet.data.target_checks import (
    check_disparity_range,
    estimate_disparity_range,
    suggested_scale,
    training_pairs,
)

MAX_DISP = 32


@pytest.fixture(scope="module")
def wide(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Middlebury-layout pairs of 128x256 with disparities of 30-60 px: beyond 32 at scale 1."""
    root = tmp_path_factory.mktemp("wide") / "mb"
    generate_synthetic_domain(root, "target", 2, 128, 256, max_disparity=60.0, min_disparity=30.0, seed=5)
    return root


def test_suggested_scale_leaves_headroom_in_steps_of_a_twentieth() -> None:
    assert suggested_scale(210, 64) == pytest.approx(0.25)  # the 1280x1110 camera
    assert suggested_scale(58, 32) == pytest.approx(0.45)
    assert suggested_scale(10, 64) == 1.0
    assert suggested_scale(10_000, 64) == pytest.approx(0.05)


def test_the_range_estimate_is_close_to_the_true_range(wide: Path) -> None:
    pairs = scan_dataset(f"middlebury:{wide}", wide.parent).pairs
    estimate = estimate_disparity_range(pairs)
    assert estimate is not None and estimate.pairs == 2
    assert 45 <= estimate.disparity_px <= 66


def test_a_target_beyond_max_disp_at_scale_one_is_one_error_naming_it_and_the_fitting_scale(wide: Path) -> None:
    spec = f"middlebury:{wide}"
    pairs = scan_dataset(spec, wide.parent).pairs
    with pytest.raises(DisparityRangeError) as error:
        check_disparity_range(spec, pairs, MAX_DISP)
    message = str(error.value)
    assert repr(spec) in message and "max_disp = 32" in message and "at scale 1" in message
    fit = float(re.search(r"\?scale=([0-9.]+)", message).group(1))
    assert 0.3 <= fit <= 0.55
    estimate = check_disparity_range(f"{spec}?scale={fit:g}", scan_dataset(f"{spec}?scale={fit:g}", wide.parent).pairs,
                                     MAX_DISP)
    assert estimate.disparity_px * fit <= MAX_DISP


def test_calib_ndisp_beyond_the_range_suggests_a_scale_without_failing(wide: Path, tmp_path: Path, caplog) -> None:
    generous = tmp_path / "generous"
    shutil.copytree(wide, generous)
    for calib in generous.glob("*/calib.txt"):
        write_calib(calib, dataclasses.replace(read_calib(calib), ndisp=100))
    spec = f"middlebury:{generous}?scale=0.5"
    with caplog.at_level(logging.WARNING, logger="ucfnet.data.target_checks"):
        estimate = check_disparity_range(spec, scan_dataset(spec, tmp_path).pairs, MAX_DISP)  # 30 px fit 32
    assert estimate.disparity_px * 0.5 <= MAX_DISP
    assert "ndisp = 100" in caplog.text and "?scale=0.25" in caplog.text


def test_a_refusal_with_a_calib_ndisp_is_its_one_message(wide: Path, tmp_path: Path, caplog) -> None:
    """Found on a 1110x1280 camera: refused at scale 1, the ndisp warning came first, a second line
    saying what the error says."""
    generous = tmp_path / "generous"
    shutil.copytree(wide, generous)
    for calib in generous.glob("*/calib.txt"):
        write_calib(calib, dataclasses.replace(read_calib(calib), ndisp=100))
    spec = f"middlebury:{generous}"
    with caplog.at_level(logging.WARNING, logger="ucfnet.data.target_checks"), \
            pytest.raises(DisparityRangeError, match=r"calib\.txt ndisp = 100") as error:
        check_disparity_range(spec, scan_dataset(spec, tmp_path).pairs, MAX_DISP)
    assert caplog.records == [] and "?scale=0.25" in str(error.value)


def test_unrectified_pairs_leave_training_unless_the_spec_keeps_them(wide: Path, tmp_path: Path, caplog) -> None:
    bent = tmp_path / "bent"
    shutil.copytree(wide, bent)
    scene = sorted(p for p in bent.iterdir() if p.is_dir())[0]
    right = read_image(scene / "im1.png")
    write_image(scene / "im1.png", np.roll(right, 4, axis=0))  # rows 4 px off
    spec = f"middlebury:{bent}"
    pairs = scan_dataset(spec, tmp_path).pairs
    with caplog.at_level(logging.WARNING, logger="ucfnet.data.target_checks"):
        kept = training_pairs({spec: pairs})
    assert [p.left.parent.name for p in kept] == [p.left.parent.name for p in pairs[1:]]
    assert "rows off by" in caplog.text and "unrectified=keep" in caplog.text
    assert len(training_pairs({f"{spec}?unrectified=keep": pairs})) == len(pairs)
