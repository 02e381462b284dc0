"""A preview figure of the synthetic domains: left, right and colourised disparity per pair.

    python -m ucfnet.data.preview docs/synthetic_samples.png [--rows 3] [--params params.yaml]

The domains are the ones ``prepare`` generates: their specs come from the params file.
"""

from __future__ import annotations

import argparse
import io
import os

from matplotlib.figure import Figure

from ucfnet.io.atomic import atomic_write_bytes
from ucfnet.config import load_params
from ucfnet.data.synthetic import SyntheticSpec, render_scene, scene_rng


def samples_figure(out_path: str | os.PathLike[str], source: SyntheticSpec, target: SyntheticSpec,
                   rows: int = 3) -> None:
    """Write a PNG grid: ``rows`` source then ``rows`` target pairs (left | right | disparity)."""
    domains = [("source", source)] * rows + [("target", target)] * rows
    # A bare Figure (no pyplot) needs no GUI backend and leaves no global state behind.
    figure = Figure(figsize=(11, 2.0 * len(domains)))
    axes = figure.subplots(len(domains), 3, squeeze=False)
    for row, (kind, spec) in enumerate(domains):
        index = row % rows
        scene = render_scene(scene_rng(spec.seed, kind, index), kind, spec.height, spec.width,
                             spec.min_disparity, spec.max_disparity, spec.grayscale)
        panels = (scene.left, scene.right, scene.disparity)
        titles = (f"{kind} {index}: left", "right",
                  f"disparity {scene.disparity.min():.1f}…{scene.disparity.max():.1f} px")
        for column, (panel, title) in enumerate(zip(panels, titles)):
            axis = axes[row, column]
            if column == 2:
                shown = axis.imshow(panel, cmap="turbo", vmin=0, vmax=spec.max_disparity)
                figure.colorbar(shown, ax=axis, fraction=0.025, pad=0.01)
            else:
                axis.imshow(panel)
            axis.set_title(title, fontsize=8)
            axis.axis("off")
    figure.tight_layout()
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", dpi=72)
    atomic_write_bytes(out_path, buffer.getvalue())


def main() -> None:
    parser = argparse.ArgumentParser(description="Preview figure of the synthetic domains of a params file")
    parser.add_argument("out", help="PNG path to write")
    parser.add_argument("--rows", type=int, default=3, help="pairs per domain")
    parser.add_argument("--params", default="params.yaml", help="params file whose prepare section to draw")
    args = parser.parse_args()
    prepare = load_params(args.params).prepare
    samples_figure(args.out, SyntheticSpec.from_params(prepare.source), SyntheticSpec.from_params(prepare.target), rows=args.rows)


if __name__ == "__main__":
    main()
