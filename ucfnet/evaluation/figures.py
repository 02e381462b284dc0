"""The report's pictures as PNG files (matplotlib, Agg backend: no display needed).

Functions take ready-to-draw data (RGB images already colourised, curves as arrays) so that the
drawing knows nothing about networks or datasets.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import matplotlib

# The backend must be chosen before pyplot is imported: figures are drawn headless in DVC stages.
matplotlib.use("Agg")

import matplotlib.pyplot as plt
import numpy as np

from ucfnet.io.atomic import atomic_path

if TYPE_CHECKING:
    from ucfnet.evaluation.sparsification import SparsificationCurve

DPI = 100


@dataclass
class Panel:
    """One image of a grid: a title and an H×W×3 RGB image (uint8, or float in [0, 1])."""

    title: str
    image: np.ndarray


def _save(fig: plt.Figure, path: str | os.PathLike[str]) -> Path:
    path = Path(path)
    try:
        with atomic_path(path, suffix=".png") as tmp:
            fig.savefig(tmp, format="png", dpi=DPI, bbox_inches="tight")
    finally:
        plt.close(fig)
    return path


def example_grid(
    path: str | os.PathLike[str], panels: Sequence[Panel], ncols: int = 3, title: str | None = None
) -> Path:
    """Draw ``panels`` row by row in a grid with ``ncols`` columns (the pseudo-label figure)."""
    if not panels:
        raise ValueError("example_grid needs at least one panel")
    ncols = min(ncols, len(panels))
    nrows = math.ceil(len(panels) / ncols)
    height, width = panels[0].image.shape[:2]
    panel_w = 4.0
    panel_h = max(panel_w * height / max(width, 1), 1.0)
    fig, axes = plt.subplots(nrows, ncols, figsize=(panel_w * ncols, (panel_h + 0.4) * nrows), squeeze=False)
    for ax in axes.flat:
        ax.axis("off")
    for ax, panel in zip(axes.flat, panels):
        ax.imshow(panel.image, interpolation="nearest")
        ax.set_title(panel.title, fontsize=9)
    if title:
        fig.suptitle(title, fontsize=11)
    return _save(fig, path)


def sparsification_figure(
    path: str | os.PathLike[str], curves: Mapping[str, Mapping[str, SparsificationCurve]], ylabel: str = "D1_all (%)"
) -> Path:
    """One axes per target, one line per uncertainty source (legend label → curve), AUC in the legend."""
    if not curves:
        raise ValueError("sparsification_figure needs at least one target")
    n = len(curves)
    fig, axes = plt.subplots(1, n, figsize=(5.0 * n, 4.0), squeeze=False)
    for ax, (target, per_source) in zip(axes.flat, curves.items()):
        for source, curve in per_source.items():
            style = "--" if source == "oracle" else "-"
            ax.plot(100.0 * np.asarray(curve.fractions), curve.values, style, marker=".",
                    label=f"{source} (AUC {curve.auc:.3f})")
        ax.set_title(target)
        ax.set_xlabel("pixels removed, most uncertain first (%)")
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    return _save(fig, path)


def rounds_figure(
    path: str | os.PathLike[str], iterations: Sequence[str], series: Mapping[str, Sequence[float | None]],
    ylabel: str = "error (%)",
) -> Path:
    """A line per series (target × metric) over the rounds (iteration 0 = pretrained)."""
    if not iterations:
        raise ValueError("rounds_figure needs at least one iteration")
    fig, ax = plt.subplots(figsize=(max(4.0, 1.2 * len(iterations) + 2.0), 4.0))
    x = np.arange(len(iterations))
    for label, values in series.items():
        y = np.array([np.nan if v is None else v for v in values], dtype=float)
        ax.plot(x, y, marker="o", label=label)
    ax.set_xticks(x, list(iterations))
    ax.set_xlabel("iteration")
    ax.set_ylabel(ylabel)
    ax.grid(alpha=0.3)
    if series:
        ax.legend(fontsize=8)
    return _save(fig, path)
