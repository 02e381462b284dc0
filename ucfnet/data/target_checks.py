"""Checks on the adaptation targets before a round trains: disparity range and rectification.

* **Range** (:func:`check_disparity_ranges`, the predict stage). A dataset's disparity range is
  estimated from OpenCV SGBM's left-right-consistent matches (uniqueness and speckle filters on)
  on up to :data:`RANGE_PAIRS` of its pairs, downscaled to :data:`RANGE_WIDTH` pixels wide (a
  third of that width searched, so about a third of the image width at the input resolution): the
  :data:`RANGE_PERCENTILE` th percentile of each pair's valid disparities, in input pixels, and the
  median of those over the pairs (one pair's stray matches do not decide it). When that range
  times the dataset's scale (``SPEC?scale=S``) exceeds the network's ``max_disp``, labels would
  saturate at ``max_disp``: one :class:`DisparityRangeError` names the dataset, its range and the
  scale that would fit it, and a Middlebury/ETH3D ``calib.txt`` ``ndisp`` too where one is given
  (``ucfnet infer`` and ``ucfnet evaluate`` make the same check). An ``ndisp`` beyond the range at
  the dataset's scale, and an estimate close to the limit, are logged as warnings with the scale
  they suggest; neither changes anything.
* **Rectification** (:func:`training_pairs`, the filter stage). Each pair's median vertical offset
  of matched ORB features (:mod:`ucfnet.data.rectification`); a pair above about one pixel is
  logged and left out of the round's labels, so adapt never trains on it, unless its spec says
  ``unrectified=keep``.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from ucfnet.data.formats import read_calib, read_image
from ucfnet.data.pairs import StereoPair
from ucfnet.data.rectification import MAX_ROW_OFFSET_PX, pair_row_alignment
from ucfnet.data.rescale import resize_image
from ucfnet.errors import DisparityRangeError
from ucfnet.data.classical_stereo import lrc_mask, sgbm_disparity
from ucfnet.spec_options import split_options

log = logging.getLogger(__name__)

#: pairs of a dataset the range is estimated on (evenly spread over it)
RANGE_PAIRS = 8
#: images are downscaled to at most this width for the range estimate
RANGE_WIDTH = 384
#: the estimated range: this percentile of SGBM's left-right-consistent disparities
RANGE_PERCENTILE = 99.0
#: a suggested scale leaves this much of max_disp free, and is rounded down to SCALE_STEP
SCALE_HEADROOM = 0.9
SCALE_STEP = 0.05
#: an estimate above this fraction of the range at the dataset's scale is logged as close
CLOSE_FRACTION = 0.9


@dataclass(frozen=True)
class RangeEstimate:
    """A dataset's estimated disparity range (input pixels) and whether SGBM's search reached it."""

    disparity_px: float
    pairs: int
    at_search_limit: bool


def suggested_scale(disparity_px: float, max_disp: float) -> float:
    """The scale a dataset reaching ``disparity_px`` should be seen at under ``max_disp``: with
    :data:`SCALE_HEADROOM`, rounded down to :data:`SCALE_STEP` (at least one step, at most 1)."""
    fit = max_disp * SCALE_HEADROOM / max(disparity_px, 1e-6)
    return min(1.0, max(SCALE_STEP, math.floor(fit / SCALE_STEP + 1e-9) * SCALE_STEP))


def auto_scale(spec: str, pairs: Sequence[StereoPair], max_disp: float) -> float:
    """The scale ``spec?scale=auto`` resolves to (the target_manifests stage asks once, and the
    manifest keeps it for every stage): the largest at which the estimated range of ``pairs`` (at
    the input resolution) fits ``max_disp`` with headroom (:func:`suggested_scale`). 1 when there
    is no pair, or no match to measure (logged)."""
    estimate = estimate_disparity_range(pairs)
    if estimate is None:
        if pairs:
            log.warning("dataset %r: SGBM found no consistent match; scale=auto keeps scale 1", spec)
        return 1.0
    scale = suggested_scale(estimate.disparity_px, max_disp)
    log.info("dataset %r: scale=auto chose %g (disparities reach %sabout %.0f px, %.0f px at that scale, of"
             " model.max_disp = %g)", spec, scale, "at least " if estimate.at_search_limit else "",
             estimate.disparity_px, estimate.disparity_px * scale, max_disp)
    return scale


def _pair_range(pair: StereoPair) -> tuple[float | None, bool]:
    left, right = read_image(pair.left), read_image(pair.right)
    factor = min(1.0, RANGE_WIDTH / left.shape[1])
    left, right = resize_image(left, factor), resize_image(right, factor)
    search = max(16, left.shape[1] // 3 // 16 * 16)
    if left.shape[1] - search <= 2:
        return None, False
    result = sgbm_disparity(left, right, search, 5, uniqueness_ratio=10, speckle_window_size=100)
    valid = lrc_mask(result.discrepancy) & (result.disparity > 0)
    if not valid.any():
        return None, False
    top = float(np.percentile(result.disparity[valid], RANGE_PERCENTILE))
    return top / factor, top >= 0.95 * (search - 1)


def estimate_disparity_range(pairs: Sequence[StereoPair]) -> RangeEstimate | None:
    """The disparity range of ``pairs`` (see the module docstring); None when SGBM found no match."""
    if not pairs:
        return None
    count = min(RANGE_PAIRS, len(pairs))
    chosen = [pairs[int(i)] for i in np.linspace(0, len(pairs) - 1, count).round().astype(int)]
    ranges = [_pair_range(pair) for pair in dict.fromkeys(chosen)]
    found = [(value, limit) for value, limit in ranges if value is not None]
    if not found:
        return None
    values = [value for value, _ in found]
    return RangeEstimate(disparity_px=float(np.median(values)), pairs=len(ranges),
                         at_search_limit=any(limit for _, limit in found))


def _calib_ndisp(pairs: Sequence[StereoPair]) -> int | None:
    values = [read_calib(pair.calib).ndisp for pair in pairs if pair.calib is not None]
    values = [value for value in values if value]
    return max(values) if values else None


def check_disparity_range(
    spec: str, pairs: Sequence[StereoPair], max_disp: float, remedy: Callable[[float], str] | None = None,
) -> RangeEstimate | None:
    """Estimate the range of ``spec``'s ``pairs``; raise :class:`DisparityRangeError` when it exceeds
    ``max_disp`` at their scale; log what ``calib.txt`` and a close estimate suggest. ``remedy``
    words the fix for a fitting scale (default: the spec with ``?scale=``)."""
    if not pairs:
        log.info("dataset %r: no pairs yet; its disparity range is not checked", spec)
        return None
    base, scale = split_options(spec)[0], pairs[0].scale
    if remedy is None:
        def remedy(fit: float) -> str:
            return f"{base}?scale={fit:g} (in params.yaml's targets and evaluate.targets, or on the command line)"
    ndisp = _calib_ndisp(pairs)
    estimate = estimate_disparity_range(pairs)
    seen = estimate.disparity_px * scale if estimate is not None else 0.0
    refused = seen > max_disp
    if ndisp is not None and ndisp * scale > max_disp and not refused:  # a refusal names ndisp itself
        log.warning("dataset %r: its calib.txt gives ndisp = %d px, %.0f px at scale %g, beyond model.max_disp ="
                    " %g; %s would fit it", spec, ndisp, ndisp * scale, scale, max_disp,
                    remedy(suggested_scale(ndisp, max_disp)))
    if estimate is None:
        log.warning("dataset %r: SGBM found no consistent match; its disparity range is not checked", spec)
        return None
    at_least = "at least " if estimate.at_search_limit else ""
    if refused:
        # calib.txt's ndisp is the dataset authors' own bound: the suggestion fits it too.
        reach = max(estimate.disparity_px, float(ndisp or 0))
        fit = suggested_scale(reach, max_disp)
        raise DisparityRangeError(
            f"dataset {spec!r}: disparities reach {at_least}about {estimate.disparity_px:.0f} px (the"
            f" {RANGE_PERCENTILE:g}th percentile of SGBM's left-right-consistent matches on {estimate.pairs}"
            f" pair(s){'' if ndisp is None else f'; calib.txt ndisp = {ndisp}'}), {seen:.0f} px at scale {scale:g},"
            f" beyond the network's model.max_disp = {max_disp:g}: its predictions and labels would saturate."
            f" Give it a scale that fits: {remedy(fit)}; scale {fit:g} sees about {reach * fit:.0f} px"
        )
    level = logging.WARNING if seen > CLOSE_FRACTION * max_disp else logging.INFO
    log.log(level, "dataset %r: disparities reach %sabout %.0f px, %.0f px at scale %g of model.max_disp = %g%s",
            spec, at_least, estimate.disparity_px, seen, scale, max_disp,
            f" (close: {remedy(suggested_scale(estimate.disparity_px, max_disp))} leaves headroom)"
            if level == logging.WARNING else "")
    return estimate


def check_disparity_ranges(pairs_by_spec: Mapping[str, Sequence[StereoPair]],
                           max_disp: float) -> dict[str, RangeEstimate | None]:
    """:func:`check_disparity_range` for every target spec, in order; the first too wide raises."""
    return {spec: check_disparity_range(spec, pairs, max_disp) for spec, pairs in pairs_by_spec.items()}


def training_pairs(pairs_by_spec: Mapping[str, Sequence[StereoPair]]) -> list[StereoPair]:
    """Every target pair once, less the unrectified ones of specs without ``unrectified=keep``
    (each logged with its row offset)."""
    kept: dict[str, StereoPair] = {}
    for spec, pairs in pairs_by_spec.items():
        keep_unrectified = split_options(spec)[1].keep_unrectified
        for pair in pairs:
            if pair.pair_id in kept:
                continue
            alignment = pair_row_alignment(pair)
            if not alignment.rectified:
                log.warning("pair %s of %r: rows off by %.2f px (median over %d ORB matches, above %g px): %s",
                            pair.left, spec, alignment.offset_px, alignment.matches, MAX_ROW_OFFSET_PX,
                            "kept (unrectified=keep)" if keep_unrectified else
                            "left out of training (add ?unrectified=keep to its spec to train on it)")
                if not keep_unrectified:
                    continue
            kept[pair.pair_id] = pair
    return list(kept.values())
