"""The small convolutions of a pre-training step, one at a time, in the layouts a fast path could use.

At the shapes of the default profile's step (width 0.25, batch 2, 128×256 crops), one thread,
median of 7 after 2 warm-ups, in milliseconds:

* 3D, forward and forward + backward: contiguous, channels-last (what the trunk uses), and the
  depth taps folded into a 2D convolution (``B·D`` images of ``3·C`` channels);
* 3D, channels-last, the backward's parts alone: input gradient, weight gradient;
* 2D, forward and forward + backward: contiguous against channels-last::

    python benchmarks/conv_layouts.py
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable

import torch
import torch.nn.functional as F

CL3 = torch.channels_last_3d
SHAPES_3D = [((2, 4, 12, 64, 128), 4), ((2, 10, 12, 64, 128), 4), ((2, 8, 16, 32, 64), 8), ((2, 17, 16, 32, 64), 8)]
SHAPES_2D = [((4, 32, 64, 128), 16), ((4, 16, 64, 128), 20), ((4, 32, 32, 64), 32), ((2, 8, 128, 256), 8)]


def ms(run: Callable[[], object], repeats: int = 7) -> float:
    """Median milliseconds of ``run`` after two warm-up calls."""
    for _ in range(2):
        run()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        run()
        times.append(time.perf_counter() - start)
    return 1e3 * statistics.median(times)


def _forward_backward(x: torch.Tensor, w: torch.Tensor, conv: Callable[..., torch.Tensor]) -> Callable[[], None]:
    def run() -> None:
        y = conv(x, w, padding=1)
        y.backward(torch.ones_like(y))
    return run


def _folded_depth(x: torch.Tensor, w: torch.Tensor) -> Callable[[], None]:
    batch, channels, depth, height, width = x.shape
    w2 = w.detach().permute(0, 2, 1, 3, 4).reshape(w.shape[0], 3 * channels, 3, 3).contiguous().requires_grad_()

    def run() -> None:
        padded = F.pad(x, (0, 0, 0, 0, 1, 1))
        taps = torch.stack([padded[:, :, k:k + depth] for k in range(3)], 1)
        images = taps.permute(0, 3, 1, 2, 4, 5).reshape(batch * depth, 3 * channels, height, width)
        y = F.conv2d(images, w2, padding=1)
        y.backward(torch.ones_like(y))
    return run


def main() -> None:
    torch.set_num_threads(1)
    print("3D (shape, C_out): forward | fwd+bwd contiguous | fwd+bwd channels-last | fwd+bwd folded depth"
          " | channels-last input grad | weight grad")
    for shape, out in SHAPES_3D:
        x = torch.randn(shape, requires_grad=True)
        w = torch.randn(out, shape[1], 3, 3, 3, requires_grad=True)
        xc = x.detach().to(memory_format=CL3).requires_grad_()
        g = torch.randn(shape[0], out, *shape[2:]).to(memory_format=CL3)

        def forward(xc: torch.Tensor = xc, w: torch.Tensor = w) -> None:
            with torch.no_grad():
                F.conv3d(xc, w, padding=1)

        def part(mask: tuple[bool, bool, bool], xc: torch.Tensor = xc, w: torch.Tensor = w,
                 g: torch.Tensor = g) -> Callable[[], object]:
            return lambda: torch.ops.aten.convolution_backward(g, xc.detach(), w.detach(), None, (1, 1, 1),
                                                               (1, 1, 1), (1, 1, 1), False, (0, 0, 0), 1, mask)

        print(f"  {shape} {out}: {ms(forward):.1f} | {ms(_forward_backward(x, w, F.conv3d)):.1f} |"
              f" {ms(_forward_backward(xc, w, F.conv3d)):.1f} | {ms(_folded_depth(x, w)):.1f} |"
              f" {ms(part((True, False, False))):.1f} | {ms(part((False, True, False))):.1f}")
    print("2D (shape, C_out): forward contiguous | fwd+bwd contiguous | forward channels-last | fwd+bwd channels-last")
    for shape, out in SHAPES_2D:
        cells = []
        for layout in (torch.contiguous_format, torch.channels_last):
            x = torch.randn(shape).to(memory_format=layout).requires_grad_()
            w = torch.randn(out, shape[1], 3, 3).to(memory_format=layout).requires_grad_()

            def forward(x: torch.Tensor = x, w: torch.Tensor = w) -> None:
                with torch.no_grad():
                    F.conv2d(x, w, padding=1)

            cells += [ms(forward), ms(_forward_backward(x, w, F.conv2d))]
        print(f"  {shape} {out}: " + " | ".join(f"{c:.1f}" for c in cells))


if __name__ == "__main__":
    main()
