"""Any stereo model as a teacher of one pair: its maps at the pair's input resolution, both views.

The teacher folder (:mod:`ucfnet.pseudo_labels.teacher_maps`) holds each pair's map at the images'
own size, whatever ``?scale=`` the round sees them at, and optionally a right-view map for the
teacher's own left-right check. :func:`pair_maps` makes both from a model given as a function of
two H×W×3 RGB [0, 1] images to the left view's disparity, so ``ucfnet teach`` (ONNX graphs) and a
model run by its own code (``scripts/psmnet_teacher.py``) make them alike.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from ucfnet.data.classical_stereo import flip_columns
from ucfnet.data.formats import read_image
from ucfnet.data.pairs import StereoPair
from ucfnet.data.rescale import disparity_to_input, resize_image

#: a stereo model: (left, right) H×W×3 RGB in [0, 1] → the left view's disparity, H×W
Disparity = Callable[[np.ndarray, np.ndarray], np.ndarray]


def pair_maps(pair: StereoPair, disparity: Disparity, right_view: bool) -> tuple[np.ndarray, np.ndarray | None]:
    """The pair's left-view map and, with ``right_view``, its right-view map (the model run on the
    mirrored, swapped pair), seen at the pair's scale and returned at its input resolution."""
    left, right = read_image(pair.left), read_image(pair.right)
    if pair.scale != 1.0:
        left, right = resize_image(left, pair.scale), resize_image(right, pair.scale)
    maps = [disparity(left, right)]
    if right_view:  # mirrored and swapped, the right view becomes a left view
        maps.append(flip_columns(disparity(flip_columns(right), flip_columns(left))))
    if pair.scale != 1.0:
        maps = [disparity_to_input(m, (pair.height, pair.width), pair.scale) for m in maps]
    return maps[0], maps[1] if right_view else None
