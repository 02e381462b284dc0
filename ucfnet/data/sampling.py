"""How an epoch's items are spread over its pairs (``rounds.rK.sampling``).

* ``pair``: one crop per pair (the paper's reading: its KITTI images share one size);
* ``pixels``: crops in proportion to each pair's pixel count, so every pixel of a pooled set of
  differently sized images is equally likely to be trained on;
* ``dataset``: each dataset (a pair's manifest ``dataset``: a built-in name or a layout kind) an
  equal share of the epoch, shared out by pixel count within it, so one large real image is not
  outweighed by many small synthetic ones.

The epoch length stays ``len(pairs)`` in every mode, so a stage's step count does not depend on it.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ucfnet.config import SAMPLINGS
from ucfnet.data.pairs import StereoPair
from ucfnet.data.rescale import scaled_size
from ucfnet.errors import DatasetError


def proportional_items(weights: Sequence[float], seed: int, epoch: int) -> np.ndarray:
    """The pair index of each of an epoch's ``len(weights)`` items, shared out by weight.

    Largest-remainder apportionment: pair i gets ``floor(q_i)`` or ``ceil(q_i)`` items, where
    ``q_i = n * weights_i / sum(weights)``; ties between equal remainders are broken at random
    from (seed, epoch), so pairs that lose a share in one epoch get it in another.
    """
    share = np.asarray(weights, dtype=np.float64)
    if share.ndim != 1 or share.size == 0 or not np.all(share > 0):
        raise DatasetError(f"sampling weights {list(weights)[:5]}: expected one positive weight per pair")
    n = share.size
    quota = n * share / share.sum()
    counts = np.floor(quota).astype(np.int64)
    jitter = np.random.default_rng([seed, epoch, 7919]).random(n) * 1e-9
    extra = np.argsort(-(quota - counts + jitter), kind="stable")[: n - int(counts.sum())]
    counts[extra] += 1
    return np.repeat(np.arange(n), counts)


def item_weights(sampling: str, pairs: Sequence[StereoPair]) -> np.ndarray | None:
    """Each pair's weight in an epoch under ``sampling`` (None: one item per pair, in order)."""
    if sampling not in SAMPLINGS:
        raise DatasetError(f"sampling {sampling!r}: expected one of {', '.join(SAMPLINGS)}")
    if sampling == "pair":
        return None
    # the pixels training sees: a pair at a scale (``?scale=``) is resized before it is cropped
    pixels = np.array([np.prod(scaled_size(pair.height, pair.width, pair.scale)) for pair in pairs],
                      dtype=np.float64)
    if sampling == "pixels":
        return pixels
    totals: dict[str, float] = {}
    for pair, count in zip(pairs, pixels):
        totals[pair.dataset] = totals.get(pair.dataset, 0.0) + count
    return pixels / np.array([totals[pair.dataset] for pair in pairs])
