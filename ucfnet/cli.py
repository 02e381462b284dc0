"""The ``ucfnet`` console script: ``infer``, ``evaluate``, ``seeds``, ``import-cfnet`` and ``export``."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

from ucfnet.errors import DatasetError, InputFileError, UCFNetError


def _runtime(args: argparse.Namespace) -> None:
    """The process-wide settings of infer and evaluate: the pixel limit and the precision."""
    from ucfnet.io.pixel_limit import set_max_pixels
    from ucfnet.runtime.precision import set_precision

    set_max_pixels(args.max_pixels)
    set_precision(args.precision)


def _infer(args: argparse.Namespace) -> None:
    from ucfnet.inference.predictor import infer_to_directory

    _runtime(args)
    if args.out.exists() and not args.out.is_dir():
        raise InputFileError(f"--out {args.out}: exists and is not a directory (infer writes a folder of maps)")
    written = infer_to_directory(args.checkpoint, args.left, args.right, args.out, device=args.device)
    for name, path in written.items():
        print(f"{name:>18}: {path}")


def _evaluate(args: argparse.Namespace) -> None:
    from ucfnet.evaluation.scoring import evaluate_checkpoint, format_metrics_table

    _runtime(args)
    result = evaluate_checkpoint(
        args.checkpoint, args.dataset, args.data_root, device=args.device, non_occluded=args.non_occluded,
        exclude_beyond_max_disp=args.exclude_beyond_max_disp,
    )
    if result.counts.n_pixels == 0:
        raise DatasetError(f"{args.dataset}: no valid ground-truth pixel to score ({result.protocol}) in"
                           f" {len(result.pairs)} pairs; nothing was written")
    print(format_metrics_table(result))
    if args.json is not None:
        result.to_json(args.json)
        print(f"metrics written to {args.json}")


def _seeds(args: argparse.Namespace) -> None:
    import json

    from ucfnet.evaluation.seeds import experiments_from_exp_show, run_exp_show, seed_report
    from ucfnet.io.atomic import atomic_write_text

    if args.exp_show is None:
        payload = run_exp_show()
    else:
        try:
            payload = json.loads(args.exp_show.read_text())
        except (OSError, json.JSONDecodeError) as error:
            raise InputFileError(f"{args.exp_show}: not a readable `dvc exp show --json` file ({error})") from error
    experiments = experiments_from_exp_show(payload)
    if args.names:
        unknown = sorted(set(args.names) - {e.name for e in experiments})
        if unknown:
            raise InputFileError(f"--names: no finished experiment named {', '.join(unknown)} in dvc exp show")
        experiments = [e for e in experiments if e.name in args.names]
    report = seed_report(experiments)
    print(report)
    if args.out is not None:
        atomic_write_text(args.out, report)
        print(f"written to {args.out}")


def _import_cfnet(args: argparse.Namespace) -> None:
    from ucfnet.interop.cfnet import format_summary, import_cfnet

    result = import_cfnet(args.checkpoint, args.out, activation=args.activation)
    print(format_summary(result, args.out))


def _export(args: argparse.Namespace) -> None:
    from ucfnet.data.formats import read_image
    from ucfnet.interop.onnx_export import export_onnx, onnx_session, run_onnx

    if args.out.exists() and args.out.is_dir():
        raise InputFileError(f"{args.out}: is a directory (expected the .onnx file to write)")
    result = export_onnx(args.checkpoint, args.out, args.height, args.width, with_area=args.area)
    print(f"{result.path}: ONNX opset {result.opset}, {result.size_bytes / 2**20:.1f} MiB, inputs left, right"
          f" (1x3x{result.height}x{result.width} float32 RGB in [0, 1]), outputs {', '.join(result.outputs)}")
    check_left, check_right = args.check
    if check_left is not None:
        import numpy as np
        import torch

        from ucfnet.inference.predictor import predict_pair
        from ucfnet.io.checkpoints import load_checkpoint

        left, right = read_image(check_left), read_image(check_right)
        onnx_out = run_onnx(onnx_session(result.path), left, right)
        with torch.inference_mode():
            reference = predict_pair(load_checkpoint(args.checkpoint), left, right, "cpu")
        delta = float(np.abs(onnx_out["disparity"] - reference.disparity).max())
        print(f"onnxruntime vs PyTorch on {check_left.name}: max |Δ disparity| {delta:.2e} px")


def _positive_int(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"{text}: expected a positive number")
    return value


def _runtime_arguments(parser: argparse.ArgumentParser) -> None:
    from ucfnet.io.pixel_limit import DEFAULT_MAX_PIXELS
    from ucfnet.runtime.precision import PRECISIONS

    parser.add_argument("--precision", choices=PRECISIONS, default="fp32",
                        help="prediction arithmetic: fp32, or bf16 autocast (default: fp32)")
    parser.add_argument("--max-pixels", type=_positive_int, default=DEFAULT_MAX_PIXELS,
                        help=f"refuse an image above this many pixels, from its header (default: {DEFAULT_MAX_PIXELS})")


def build_parser() -> argparse.ArgumentParser:
    """The argument parser (exposed for tests and docs)."""
    parser = argparse.ArgumentParser(prog="ucfnet", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)

    infer = sub.add_parser("infer", help="disparity and uncertainty maps for one stereo pair")
    infer.add_argument("--checkpoint", required=True, type=Path, help="a ucfnet checkpoint (.pt)")
    infer.add_argument("left", type=Path, help="left image")
    infer.add_argument("right", type=Path, help="right image")
    infer.add_argument("--out", required=True, type=Path, help="output folder")
    infer.add_argument("--device", default="auto", help="auto, cpu or cuda:N (default: auto)")
    _runtime_arguments(infer)
    infer.set_defaults(run=_infer)

    evaluate = sub.add_parser("evaluate", help="EPE, D1, bad-1/2/3 of a checkpoint on a labelled dataset")
    evaluate.add_argument("--checkpoint", required=True, type=Path, help="a ucfnet checkpoint (.pt)")
    evaluate.add_argument(
        "--dataset", required=True,
        help="dataset spec: middlebury:DIR, eth3d:DIR, kitti2015:DIR, kitti2012:DIR, sceneflow:DIR, "
        "synthetic-target, middlebury-motorcycle, …",
    )
    evaluate.add_argument("--json", type=Path, default=None, help="also write the metrics as JSON here")
    evaluate.add_argument("--data-root", type=Path, default=Path("data"), help="where built-in datasets live")
    evaluate.add_argument("--non-occluded", action="store_true", help="score non-occluded pixels only")
    evaluate.add_argument("--exclude-beyond-max-disp", action="store_true",
                          help="leave out ground truth at or beyond the network's max_disp (default: score every"
                               " valid pixel, as the benchmarks do)")
    evaluate.add_argument("--device", default="auto", help="auto, cpu or cuda:N (default: auto)")
    _runtime_arguments(evaluate)
    evaluate.set_defaults(run=_evaluate)

    seeds = sub.add_parser("seeds", help="mean ± std over seeds of the DVC experiments (dvc exp show)")
    seeds.add_argument("--exp-show", type=Path, default=None,
                       help="a saved `dvc exp show --json` output (default: run it here)")
    seeds.add_argument("--out", type=Path, default=None, help="also write the markdown tables here")
    seeds.add_argument("--names", nargs="+", default=None,
                       help="only these experiments (e.g. leave out one that ran a single stage)")
    seeds.set_defaults(run=_seeds)

    cfnet = sub.add_parser("import-cfnet", help="a ucfnet checkpoint from a published CFNet checkpoint (SceneFlow)")
    cfnet.add_argument("checkpoint", type=Path, help="the CFNet checkpoint (a .ckpt with a 'model' state dict)")
    cfnet.add_argument("--out", required=True, type=Path, help="the ucfnet checkpoint to write (.pt)")
    cfnet.add_argument("--activation", choices=("mish", "relu"), default="mish",
                       help="mish for CFNet's main model, relu for its models/relu variant (default: mish)")
    cfnet.set_defaults(run=_import_cfnet)
    export = sub.add_parser("export", help="the checkpoint's network as an ONNX graph (disparity, σ, U_area)")
    export.add_argument("--checkpoint", required=True, type=Path, help="a ucfnet checkpoint (.pt)")
    export.add_argument("--format", choices=("onnx",), default="onnx", help="the graph format (onnx)")
    export.add_argument("--height", required=True, type=_positive_int, help="input height the graph is fixed to")
    export.add_argument("--width", required=True, type=_positive_int, help="input width the graph is fixed to")
    export.add_argument("--area", action="store_true", help="also output the area-level uncertainty")
    export.add_argument("--check", nargs=2, type=Path, default=(None, None), metavar=("LEFT", "RIGHT"),
                        help="compare onnxruntime with PyTorch on this pair (of the graph's size)")
    export.add_argument("out", type=Path, help="the .onnx file to write")
    export.set_defaults(run=_export)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; user-caused errors print one line and return exit code 2."""
    args = build_parser().parse_args(argv)
    try:
        args.run(args)
    except UCFNetError as exc:
        print(f"ucfnet {args.command}: error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
