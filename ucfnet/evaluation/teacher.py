"""The classical teacher as a reference in the evaluation: SGBM's own score, and every model's on SGBM's pixels.

The adaptation's proxy filters learn from OpenCV SGBM, so the evaluation answers two questions per
target: does the network beat SGBM densely (SGBM's holes count as errors, as a dense benchmark
counts them), and how does it do on the pixels SGBM does keep (its holes left out)? SGBM runs once
per pair, whichever model is scored.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ucfnet.data.classical_stereo import LRCResult, check_sgbm_fits, sgbm_at_scale
from ucfnet.data.pairs import StereoPair
from ucfnet.metrics import ErrorCounts, error_counts

#: the pseudo-model name SGBM's own metrics are stored under
SGBM_MODEL = "sgbm"


@dataclass
class TeacherReference:
    """SGBM (``num_disparities``, ``block_size``) scored beside the models, pooled per target."""

    num_disparities: int
    block_size: int
    _results: dict[str, LRCResult] = field(default_factory=dict)
    _own: dict[str, ErrorCounts] = field(default_factory=dict)
    _scored: set[tuple[str, str]] = field(default_factory=set)
    _kept_pixels: dict[str, int] = field(default_factory=dict)
    _on_kept: dict[tuple[str, str], ErrorCounts] = field(default_factory=dict)

    def result(self, pair: StereoPair, left: np.ndarray, right: np.ndarray) -> LRCResult:
        """SGBM with its left-right check on ``pair`` (computed once, then reused)."""
        if pair.pair_id not in self._results:
            check_sgbm_fits(pair, self.num_disparities, self.block_size)
            self._results[pair.pair_id] = sgbm_at_scale(left, right, self.num_disparities, self.block_size,
                                                        pair.scale)
        return self._results[pair.pair_id]

    def score(self, target: str, model: str, pair: StereoPair, left: np.ndarray, right: np.ndarray,
              prediction: np.ndarray, gt: np.ndarray, valid: np.ndarray) -> None:
        """Add one pair: ``model``'s error on the pixels SGBM keeps, and SGBM's own (first time only)."""
        sgbm = self.result(pair, left, right)
        kept = valid & (sgbm.disparity > 0)
        counts = error_counts(prediction, gt, mask=kept)
        self._on_kept[target, model] = self._on_kept.get((target, model), ErrorCounts()).add(counts)
        if (target, pair.pair_id) not in self._scored:
            self._scored.add((target, pair.pair_id))
            self._own[target] = self._own.get(target, ErrorCounts()).add(error_counts(sgbm.disparity, gt, mask=valid))
            self._kept_pixels[target] = self._kept_pixels.get(target, 0) + int(kept.sum())

    def sgbm_metrics(self, target: str, n_pairs: int) -> dict[str, float] | None:
        """SGBM's dense metrics on ``target`` (holes are errors) and the share of scored pixels it keeps."""
        own = self._own.get(target)
        if own is None or own.n_pixels == 0:
            return None
        return {**own.as_metrics(), "n_pairs": n_pairs, "density": 100.0 * self._kept_pixels[target] / own.n_pixels}

    def on_kept(self, target: str, model: str) -> dict[str, float] | None:
        """``model``'s metrics on the pixels SGBM keeps on ``target``."""
        counts = self._on_kept.get((target, model))
        return None if counts is None else counts.as_metrics()
