"""The real Middlebury 2014 "Motorcycle" pair that scikit-image ships, as a Middlebury-layout scene.

``skimage.data.stereo_motorcycle()`` holds the pair at quarter resolution (500×741) with its
ground truth (``inf`` where invalid). The calibration is the published full-size one scaled to that
width: focal length, ``doffs`` and ``ndisp`` scale by 741/2964; the baseline (mm) does not.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np
from skimage import data as skdata

from ucfnet.io.atomic import atomic_directory
from ucfnet.data.formats import Calibration, write_calib, write_image, write_pfm

SCENE_NAME = "motorcycle"

#: Middlebury 2014 Motorcycle, full resolution (calib.txt of the dataset)
FULL_WIDTH = 2964
FULL_HEIGHT = 1988
FULL_FOCAL = 3979.911
FULL_DOFFS = 124.343
FULL_CX = 1244.772
FULL_CY = 1019.507
FULL_NDISP = 270
BASELINE_MM = 193.001


def motorcycle_calibration(width: int, height: int, vmin: float | None = None,
                           vmax: float | None = None) -> Calibration:
    """The Motorcycle calibration scaled from 2964 px wide to ``width`` px wide."""
    scale = width / FULL_WIDTH
    return Calibration(
        focal=FULL_FOCAL * scale, baseline=BASELINE_MM, doffs=FULL_DOFFS * scale, width=width,
        height=height, ndisp=math.ceil(FULL_NDISP * scale), vmin=vmin, vmax=vmax,
        cx=FULL_CX * scale, cy=FULL_CY * scale,
    )


def prepare_motorcycle(out_dir: str | os.PathLike[str]) -> Path:
    """Write ``out_dir/motorcycle/{im0.png, im1.png, disp0GT.pfm, calib.txt}``; returns the scene dir.

    ``out_dir`` is replaced as a whole, atomically.
    """
    left, right, disparity = skdata.stereo_motorcycle()
    height, width = disparity.shape
    out_dir = Path(out_dir)
    with atomic_directory(out_dir) as tmp:
        scene = tmp / SCENE_NAME
        scene.mkdir()
        write_image(scene / "im0.png", left)
        write_image(scene / "im1.png", right)
        # Kept as shipped: inf marks invalid pixels, as in the Middlebury files.
        write_pfm(scene / "disp0GT.pfm", disparity)
        valid = disparity[np.isfinite(disparity)]
        calib = motorcycle_calibration(width, height, float(valid.min()), float(valid.max()))
        write_calib(scene / "calib.txt", calib)
    return out_dir / SCENE_NAME
