"""ONNX export parity and onnxruntime against PyTorch on the CPU.

* Parity: the trained checkpoint exported at the motorcycle's size; onnxruntime and PyTorch
  (fast kernels, as ``ucfnet infer`` runs) on the real Middlebury pair: max |Δ disparity|,
  max |Δ σ| and the bad-2 of each against the ground truth.
* Speed: the median forward of onnxruntime and PyTorch (fast and reference kernels) at the default
  profile's size (the trained checkpoint, 192×384) and at the paper's (256×512, max_disp 256,
  width 1.0, random weights with calibrated batch norm), same thread count.

    python benchmarks/onnx_runtime.py [--checkpoint runs/iterate/model.pt] [--threads 2] [--runs 3]

Needs the export extra (``pip install -e ".[export]"``).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from ucfnet.data.formats import read_disparity, read_image
from ucfnet.evaluation.scoring import pairs_with_ground_truth
from ucfnet.inference.predictor import predict_pair
from ucfnet.interop.onnx_export import export_onnx, onnx_session, run_onnx
from ucfnet.io.checkpoints import load_checkpoint, save_checkpoint
from ucfnet.metrics import disparity_metrics
from ucfnet.models.ops.switch import use_kernels
from ucfnet.models.stereo.network import UCFNet

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "benchmarks"))

from forward import calibrate_batch_norm  # noqa: E402


def _median(fn, runs: int) -> float:
    fn()
    times = []
    for _ in range(runs):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def parity(checkpoint: Path, data_root: Path, workdir: Path, threads: int) -> None:
    pair = pairs_with_ground_truth("middlebury-motorcycle", data_root)[0]
    left, right, gt = read_image(pair.left), read_image(pair.right), read_disparity(pair.disparity)
    graph = export_onnx(checkpoint, workdir / "motorcycle.onnx", *left.shape[:2])
    onnx_out = run_onnx(onnx_session(graph.path, threads), left, right)
    with torch.inference_mode():
        torch_out = predict_pair(load_checkpoint(checkpoint), left, right, "cpu")
    bad2 = {name: disparity_metrics(d, gt)["bad2"] for name, d in
            (("onnxruntime", onnx_out["disparity"]), ("pytorch", torch_out.disparity))}
    print(f"parity on the motorcycle ({left.shape[1]}x{left.shape[0]}, {checkpoint}), opset {graph.opset}:")
    print(f"  max |Δ disparity| {np.abs(onnx_out['disparity'] - torch_out.disparity).max():.2e} px, "
          f"max |Δ σ| {np.abs(onnx_out['sigma'] - torch_out.sigma).max():.2e} px")
    print(f"  bad-2 onnxruntime {bad2['onnxruntime']:.3f} %, PyTorch {bad2['pytorch']:.3f} %, "
          f"difference {bad2['onnxruntime'] - bad2['pytorch']:+.3f} points")


def speed(name: str, checkpoint: Path, height: int, width: int, workdir: Path, threads: int, runs: int) -> None:
    graph = export_onnx(checkpoint, workdir / f"{name}.onnx", height, width)
    session = onnx_session(graph.path, threads)
    rng = np.random.default_rng(0)
    left = rng.random((height, width, 3), dtype=np.float32)
    right = np.roll(left, -8, axis=1)
    stereo = load_checkpoint(checkpoint).stereo
    tensors = [torch.from_numpy(image.transpose(2, 0, 1)[None].copy()) for image in (left, right)]
    results = {"onnxruntime": _median(lambda: run_onnx(session, left, right), runs)}
    for kernels in ("fast", "reference"):
        with use_kernels(kernels), torch.inference_mode():
            results[f"pytorch ({kernels})"] = _median(lambda: stereo(*tensors), runs)
    print(f"{name:<8} {height}x{width} " + "  ".join(f"{k} {v:.3f} s" for k, v in results.items()), flush=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--checkpoint", type=Path, default=REPO / "runs" / "iterate" / "model.pt")
    parser.add_argument("--data-root", type=Path, default=REPO / "data")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--skip-paper", action="store_true", help="leave out the paper-size speed row")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    with tempfile.TemporaryDirectory(prefix="ucfnet-onnx-") as tmp:
        workdir = Path(tmp)
        parity(args.checkpoint, args.data_root, workdir, args.threads)
        print(f"median forward over {args.runs} runs after a warm-up, {args.threads} threads:")
        speed("default", args.checkpoint, 192, 384, workdir, args.threads, args.runs)
        if not args.skip_paper:
            torch.manual_seed(0)
            model = UCFNet(max_disp=256, width=1.0)
            probe = torch.rand(1, 3, 256, 512)
            calibrate_batch_norm(model, probe, torch.roll(probe, -8, dims=-1))
            speed("paper", save_checkpoint(workdir / "paper.pt", stereo=model.eval()), 256, 512, workdir,
                  args.threads, args.runs)


if __name__ == "__main__":
    main()
