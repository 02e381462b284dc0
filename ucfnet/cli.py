"""The ``ucfnet`` console script: ``infer``, ``evaluate``, ``seeds``, ``results``, ``import-cfnet``, ``export``,
``teach``, ``student`` and ``campaign``."""

from __future__ import annotations

import argparse
import dataclasses
import functools
import os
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


def _writable_location(path: Path, flag: str) -> None:
    """Refuse ``path`` before any work when its nearest existing folder cannot take it."""
    ancestor = path.parent
    while not ancestor.exists() and ancestor != ancestor.parent:
        ancestor = ancestor.parent
    if not ancestor.is_dir():
        raise InputFileError(f"{flag} {path}: {ancestor} is not a folder, so nothing can be written there")
    if not os.access(ancestor, os.W_OK | os.X_OK):
        raise InputFileError(f"{flag} {path}: {ancestor} is not writable (read-only or no permission)")


def _output_file(path: Path, flag: str) -> None:
    """Refuse an output file path that is a folder or cannot be written, before any work."""
    if path.is_dir():
        raise InputFileError(f"{flag} {path}: is a directory (expected the file to write)")
    _writable_location(path, flag)


def _output_folder(path: Path, flag: str) -> None:
    """Refuse an output folder path that is a file or cannot be written, before any work."""
    if path.exists() and not path.is_dir():
        raise InputFileError(f"{flag} {path}: exists and is not a directory (infer writes a folder of maps)")
    _writable_location(path / "disparity.pfm", flag)


def _infer(args: argparse.Namespace) -> None:
    _runtime(args)
    _output_folder(args.out, "--out")
    if args.dataset is not None:
        _infer_dataset(args)
        return
    from ucfnet.data.pairs import TARGET_DOMAIN, make_pair
    from ucfnet.data.rescale import check_scale_fits
    from ucfnet.data.target_checks import check_disparity_range
    from ucfnet.inference.predictor import infer_to_directory
    from ucfnet.io.checkpoints import load_checkpoint
    from ucfnet.runtime.devices import resolve_device

    pair = dataclasses.replace(make_pair(args.left, args.right, dataset="pair", domain=TARGET_DOMAIN,
                                         split="unlabelled"), scale=args.scale)
    check_scale_fits([pair], f"--scale {args.scale:g}")
    device = resolve_device(args.device)
    checkpoint = load_checkpoint(args.checkpoint, device)
    if not args.no_range_check:
        check_disparity_range(f"{args.left} {args.right}", [pair],
                              float(checkpoint.stereo.config["max_disp"]),
                              remedy=lambda fit: f"--scale {fit:g}")
    written = infer_to_directory(args.checkpoint, args.left, args.right, args.out, device=device,
                                 checkpoint=checkpoint, scale=args.scale)
    for name, path in written.items():
        print(f"{name:>18}: {path}")


def _spec_scale_fits(spec: str, data_root: Path) -> None:
    """:func:`~ucfnet.data.rescale.check_scale_fits` for every pair of a dataset spec that names a
    ``?scale=``; ``scale=auto`` (chosen by the pipeline's target_manifests stage) is refused in one line."""
    from ucfnet.data.rescale import check_scale_fits
    from ucfnet.data.specs import resolve_dataset
    from ucfnet.spec_options import split_options

    base, options = split_options(spec)
    if options.scale is None:
        raise DatasetError(f"{spec}: scale=auto is chosen by the pipeline (params.yaml's targets); on the command"
                           f" line give a number, e.g. {base}?scale=0.5 (without ?scale= the range check names"
                           " one that fits)")
    if options.scale != 1.0:
        check_scale_fits(resolve_dataset(spec, data_root), spec)


def _infer_dataset(args: argparse.Namespace) -> None:
    from ucfnet.inference.folder import infer_folder

    _spec_scale_fits(args.dataset, args.data_root)
    run = infer_folder(args.checkpoint, args.dataset, args.out, args.data_root, device=args.device,
                       check_range=not args.no_range_check)
    print(f"{args.dataset}: {len(run.written)} pairs written, {len(run.skipped)} skipped (already complete)"
          f" in {run.seconds:.1f} s ({run.pairs_per_second:.2f} pairs/s); record {run.record_path}")


def _check_infer_inputs(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """One pair (LEFT RIGHT) or one dataset (--dataset), exactly one of them: else an argparse error."""
    given = [name for name in ("left", "right") if getattr(args, name) is not None]
    if args.dataset is not None and given:
        parser.error("give either LEFT RIGHT (one pair) or --dataset SPEC (every pair of a dataset), not both")
    if args.dataset is None and len(given) < 2:
        parser.error("RIGHT is missing: one pair needs LEFT and RIGHT" if given else
                     "give LEFT RIGHT (one pair) or --dataset SPEC (every pair of a dataset)")
    if args.dataset is not None and args.scale != 1.0:
        parser.error("--scale is for one pair (LEFT RIGHT); a dataset takes its scale in the spec: SPEC?scale=S")


def _evaluate(args: argparse.Namespace) -> None:
    from ucfnet.evaluation.scoring import evaluate_checkpoint, format_metrics_table

    _runtime(args)
    if args.json is not None:
        _output_file(args.json, "--json")
    _spec_scale_fits(args.dataset, args.data_root)
    result = evaluate_checkpoint(
        args.checkpoint, args.dataset, args.data_root, device=args.device, non_occluded=args.non_occluded,
        exclude_beyond_max_disp=args.exclude_beyond_max_disp, check_range=not args.no_range_check,
    )
    if result.counts.n_pixels == 0:
        raise DatasetError(f"{args.dataset}: no valid ground-truth pixel to score ({result.protocol}) in"
                           f" {len(result.pairs)} pairs; nothing was written")
    print(format_metrics_table(result))
    if args.json is not None:
        result.to_json(args.json)
        print(f"metrics written to {args.json}")


def _campaign(args: argparse.Namespace) -> None:
    import torch

    from ucfnet.runtime.allocator import keep_freed_memory
    from ucfnet.runtime.devices import resolve_device
    from ucfnet.training.campaign import (
        CampaignConfig,
        export_ema,
        prepare_eval_data,
        read_config,
        run_piece,
        zero_shot_evaluator,
    )

    keep_freed_memory()  # as every stage does: no page faults re-zeroing each step's volumes
    if args.threads:
        torch.set_num_threads(args.threads)
    device = resolve_device(args.device)
    if args.export is not None:
        _output_file(args.export, "--export")
        print(f"EMA weights written to {export_ema(args.dir, args.export)}")
        return
    if args.release:
        from ucfnet.training.release import cut_release

        record = cut_release(args.dir, args.weights_dir, Path("params.yaml"))
        print(f"released step {record['step']} as {args.weights_dir / record['file']} (SHA-256 {record['sha256']});"
              f" params.yaml's pretrain.init_checkpoint points at it; `ucfnet results` regenerates its card")
        return
    config = read_config(args.dir) if (args.dir / "config.json").is_file() else None
    recipe = {key: value for key, value in (("init_checkpoint", args.init_checkpoint and str(args.init_checkpoint)),
                                            ("total_steps", args.total_steps)) if value is not None}
    if recipe:  # a new campaign's recipe (a resume with another one is refused)
        config = dataclasses.replace(config or CampaignConfig(), **recipe)
    eval_sets = config.eval_sets if config is not None else None
    evaluator = None
    if not args.no_eval:
        sets = prepare_eval_data(args.data_root, eval_sets)
        evaluator = zero_shot_evaluator(sets, args.data_root, device)
    state = run_piece(args.dir, Path("."), budget_s=args.hours * 3600, checkpoint_s=args.checkpoint_minutes * 60,
                      device=device, evaluator=evaluator, max_steps=args.max_steps, workers=args.workers,
                      config=config)
    print(f"campaign {args.dir}: step {state.step}, piece {state.pieces}, {state.wall_s / 3600:.2f} h in all")


def _seeds(args: argparse.Namespace) -> None:
    import json

    from ucfnet.evaluation.seeds import (
        experiments_from_exp_show,
        experiments_from_payload,
        run_exp_show,
        seed_report,
        seeds_payload,
    )
    from ucfnet.io.atomic import atomic_write_text
    from ucfnet.io.jsonio import write_json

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
    if args.keep is not None:
        try:
            kept = experiments_from_payload(json.loads(args.keep.read_text()))
        except (OSError, ValueError, KeyError, TypeError, AttributeError) as error:
            raise InputFileError(f"--keep {args.keep}: not a readable `ucfnet seeds --json` file ({error})") from error
        fresh = {e.name for e in experiments}
        experiments = [e for e in kept if e.name not in fresh] + experiments
    report = seed_report(experiments)
    print(report)
    if args.out is not None:
        atomic_write_text(args.out, report)
        print(f"written to {args.out}")
    if args.json is not None:
        write_json(args.json, seeds_payload(experiments))
        print(f"written to {args.json}")


def _results(args: argparse.Namespace) -> None:
    from ucfnet.evaluation.results_tables import DOCUMENTS, stale_documents

    stale = stale_documents(args.root, write=not args.check)
    if args.check and stale:
        raise InputFileError(f"generated results tables differ from the committed metrics in {', '.join(stale)};"
                             " run `ucfnet results` to regenerate them")
    verb = "rewritten" if stale else "up to date"
    print(f"{', '.join(stale) if stale else ', '.join(DOCUMENTS)}: {verb}")


def _import_cfnet(args: argparse.Namespace) -> None:
    from ucfnet.interop.cfnet import format_summary, import_cfnet

    result = import_cfnet(args.checkpoint, args.out, activation=args.activation)
    print(format_summary(result, args.out))


def _export(args: argparse.Namespace) -> None:
    from ucfnet.data.formats import read_image
    from ucfnet.interop.onnx_export import export_onnx, onnx_session, run_onnx
    from ucfnet.io.pixel_limit import set_max_pixels

    set_max_pixels(args.max_pixels)
    _output_file(args.out, "export")
    check_left, check_right = args.check
    if check_left is not None:
        _check_pair_size(check_left, check_right, args.height, args.width)
    result = export_onnx(args.checkpoint, args.out, args.height, args.width, with_area=args.area)
    print(f"{result.path}: ONNX opset {result.opset}, {result.size_bytes / 2**20:.1f} MiB, inputs left, right"
          f" (1x3x{result.height}x{result.width} float32 RGB in [0, 1]), outputs {', '.join(result.outputs)}")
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


def _teach(args: argparse.Namespace) -> None:
    from ucfnet.inference.folder import dataset_pairs_for_inference
    from ucfnet.interop.onnx_teacher import OnnxTeacher, OnnxTeacherSpec, write_teacher_maps
    from ucfnet.io.pixel_limit import set_max_pixels

    set_max_pixels(args.max_pixels)
    _output_folder(args.out, "--out")
    pairs: dict[str, object] = {}
    for spec in args.dataset:
        _spec_scale_fits(spec, args.data_root)
        pairs.update((pair.pair_id, pair) for pair in dataset_pairs_for_inference(spec, args.data_root))
    spec = OnnxTeacherSpec(left_input=args.left_input, right_input=args.right_input, output=args.output,
                           normalise=args.normalise, multiple=args.multiple, sign=-1 if args.negate else 1)
    teachers = [OnnxTeacher(model, spec, threads=args.threads) for model in args.onnx]
    record = write_teacher_maps(teachers, list(pairs.values()), args.out, right_view=args.right_view)
    views = "left- and right-view maps" if args.right_view else "left-view maps"
    models = ", ".join(str(model) for model in args.onnx)
    print(f"{args.out}: {record['n_pairs']} pairs' {views} from {models} in {record['seconds']:.1f} s; rounds"
          f" read it as teacher.maps: {args.out}")


def _student(args: argparse.Namespace) -> None:
    from ucfnet.training.student import write_student_start

    _output_file(args.out, "--out")
    start = write_student_start(args.checkpoint, args.out, args.cascade_planes,
                                refinement=False if args.no_refinement else None)
    without, refinement = ("", "") if start.refinement else (", without its refinement", ", model.refinement: false")
    print(f"{start.path}: {args.checkpoint}'s network ({start.steps} pre-training steps) at cascade planes"
          f" {start.planes} (was {start.source_planes}){without}; rounds start from it with pretrain.init_checkpoint:"
          f" {start.path}, model.cascade_planes: {start.planes}{refinement}")


def _check_pair_size(left: Path, right: Path, height: int, width: int) -> None:
    """Refuse a --check pair that is not of the graph's fixed size, before exporting."""
    from ucfnet.data.formats import image_size

    for path in (left, right):
        size = image_size(path)
        if size != (height, width):
            raise InputFileError(f"--check {path}: {size[1]}x{size[0]} pixels, but the graph is fixed to"
                                 f" --width {width} --height {height} (export at the pair's size)")


def _positive_int(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"{text}: expected a positive number")
    return value


def _scale(text: str) -> float:
    value = float(text)
    if not 0 < value <= 1:
        raise argparse.ArgumentTypeError(f"{text}: expected a scale with 0 < S <= 1")
    return value


def _range_check_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--no-range-check", action="store_true",
                        help="predict even when the pairs' disparities (SGBM's estimate) exceed the network's"
                             " max_disp at their scale (default: refuse, naming the scale that fits)")


def _runtime_arguments(parser: argparse.ArgumentParser) -> None:
    from ucfnet.runtime.precision import PRECISIONS

    parser.add_argument("--precision", choices=PRECISIONS, default="fp32",
                        help="prediction arithmetic: fp32, or bf16 autocast (default: fp32)")
    _max_pixels_argument(parser)


def _max_pixels_argument(parser: argparse.ArgumentParser) -> None:
    from ucfnet.io.pixel_limit import DEFAULT_MAX_PIXELS

    parser.add_argument("--max-pixels", type=_positive_int, default=DEFAULT_MAX_PIXELS,
                        help=f"refuse an image above this many pixels, from its header (default: {DEFAULT_MAX_PIXELS})")


def _teach_parser(sub: argparse._SubParsersAction) -> None:
    teach = sub.add_parser("teach", help="an ONNX stereo model's disparity maps for every pair: a teacher's folder"
                                         " (rounds.rK.teacher.maps)")
    teach.add_argument("--onnx", required=True, type=Path, action="append",
                       help="the teacher, an ONNX stereo model (.onnx); repeat for graphs of several fixed sizes"
                            " (each pair goes to the smallest that holds it)")
    teach.add_argument("--dataset", required=True, action="append",
                       help="a dataset spec whose pairs it labels (repeat for several; SPEC?scale=S: seen at S)")
    teach.add_argument("--out", required=True, type=Path, help="the maps folder to write (replaced as a whole)")
    teach.add_argument("--left-input", default=None, help="the graph's left image input (default: its first)")
    teach.add_argument("--right-input", default=None, help="the graph's right image input (default: its second)")
    teach.add_argument("--output", default=None, help="the graph's disparity output (default: its first)")
    teach.add_argument("--normalise", choices=("unit", "byte", "imagenet"), default="unit",
                       help="pixels as the model wants them: unit RGB [0, 1] (ucfnet export), byte [0, 255],"
                            " imagenet mean/std (default: unit)")
    teach.add_argument("--multiple", type=_positive_int, default=32,
                       help="pad the images to a multiple of this where the graph's size is free (default: 32)")
    teach.add_argument("--negate", action="store_true", help="the output is horizontal flow (negative disparity)")
    teach.add_argument("--right-view", action="store_true",
                       help="also the right-view maps (the mirrored, swapped pair) in right/: the teacher's own"
                            " left-right check, teacher.lrc_px")
    teach.add_argument("--threads", type=int, default=0, help="onnxruntime threads (default: 0, its own)")
    teach.add_argument("--data-root", type=Path, default=Path("data"), help="where built-in datasets live")
    _max_pixels_argument(teach)
    teach.set_defaults(run=_teach)


def build_parser() -> argparse.ArgumentParser:
    """The argument parser (exposed for tests and docs)."""
    from ucfnet.io.pixel_limit import DEFAULT_MAX_PIXELS

    parser = argparse.ArgumentParser(prog="ucfnet", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)

    infer = sub.add_parser("infer", help="disparity and uncertainty maps for one stereo pair or a whole dataset",
                           usage="%(prog)s --checkpoint CKPT (LEFT RIGHT | --dataset SPEC) --out DIR [options]")
    infer.add_argument("--checkpoint", required=True, type=Path, help="a ucfnet checkpoint (.pt)")
    infer.add_argument("left", type=Path, nargs="?", default=None, help="left image (one pair)")
    infer.add_argument("right", type=Path, nargs="?", default=None, help="right image (one pair)")
    infer.add_argument("--dataset", default=None,
                       help="instead of one pair, every pair of a dataset spec (pairs:DIR, middlebury:DIR, eth3d:DIR,"
                            " kitti2015:DIR, …, a built-in name; SPEC?scale=S to predict at scale S), one"
                            " sub-folder a pair; resumable")
    infer.add_argument("--scale", type=_scale, default=1.0,
                       help="one pair: the network sees it resized by S (0 < S <= 1); the maps are written at the"
                            " input resolution, disparity and σ divided by S (default: 1)")
    infer.add_argument("--data-root", type=Path, default=Path("data"), help="where built-in datasets live")
    infer.add_argument("--out", required=True, type=Path, help="output folder")
    infer.add_argument("--device", default="auto", help="auto, cpu or cuda:N (default: auto)")
    _range_check_argument(infer)
    _runtime_arguments(infer)
    infer.set_defaults(run=_infer, check_inputs=functools.partial(_check_infer_inputs, infer))

    evaluate = sub.add_parser("evaluate", help="EPE, D1, bad-1/2/3 of a checkpoint on a labelled dataset")
    evaluate.add_argument("--checkpoint", required=True, type=Path, help="a ucfnet checkpoint (.pt)")
    evaluate.add_argument(
        "--dataset", required=True,
        help="dataset spec: middlebury:DIR, eth3d:DIR, kitti2015:DIR, kitti2012:DIR, sceneflow:DIR, "
        "synthetic-target, middlebury-motorcycle, …; SPEC?scale=S predicts it at scale S (ground truth is scored at"
        " its own resolution)",
    )
    evaluate.add_argument("--json", type=Path, default=None, help="also write the metrics as JSON here")
    evaluate.add_argument("--data-root", type=Path, default=Path("data"), help="where built-in datasets live")
    evaluate.add_argument("--non-occluded", action="store_true", help="score non-occluded pixels only")
    evaluate.add_argument("--exclude-beyond-max-disp", action="store_true",
                          help="leave out ground truth at or beyond the network's max_disp (default: score every"
                               " valid pixel, as the benchmarks do)")
    evaluate.add_argument("--device", default="auto", help="auto, cpu or cuda:N (default: auto)")
    _range_check_argument(evaluate)
    _runtime_arguments(evaluate)
    evaluate.set_defaults(run=_evaluate)

    seeds = sub.add_parser("seeds", help="mean ± std over seeds of the DVC experiments (dvc exp show)")
    seeds.add_argument("--exp-show", type=Path, default=None,
                       help="a saved `dvc exp show --json` output (default: run it here)")
    seeds.add_argument("--out", type=Path, default=None, help="also write the markdown tables here")
    seeds.add_argument("--names", nargs="+", default=None,
                       help="only these experiments (e.g. leave out one that ran a single stage)")
    seeds.add_argument("--json", type=Path, default=None,
                       help="also write the figures as JSON (metrics/seeds.json: the README tables' seeds)")
    seeds.add_argument("--keep", type=Path, default=None,
                       help="also count the experiments of this earlier --json file (their DVC experiments may be"
                            " gone); one named again is taken from dvc exp show")
    seeds.set_defaults(run=_seeds)

    results = sub.add_parser("results", help="regenerate the results tables of the README and docs from metrics/")
    results.add_argument("--check", action="store_true",
                         help="change nothing; fail when a generated table differs from the committed files")
    results.add_argument("--root", type=Path, default=Path("."), help="the project root (default: .)")
    results.set_defaults(run=_results)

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
    export.add_argument("--max-pixels", type=_positive_int, default=DEFAULT_MAX_PIXELS,
                        help=f"refuse a graph above this many pixels (default: {DEFAULT_MAX_PIXELS})")
    export.set_defaults(run=_export)
    _teach_parser(sub)
    student = sub.add_parser("student", help="a faster student's start: a checkpoint's network at fewer cascade"
                                             " hypothesis planes (same weights)")
    student.add_argument("--checkpoint", required=True, type=Path, help="the ucfnet checkpoint to re-plan (.pt)")
    student.add_argument("--cascade-planes", required=True, nargs=2, type=_positive_int, metavar=("QUARTER", "HALF"),
                         help="hypothesis planes of the 1/4 and 1/2 stages, multiples of 4 (the paper's: 16 12)")
    student.add_argument("--no-refinement", action="store_true",
                         help="leave the refinement module out: the cascade's last stage is the disparity")
    student.add_argument("--out", required=True, type=Path, help="the student checkpoint to write (.pt)")
    student.set_defaults(run=_student)
    campaign = sub.add_parser("campaign", help="resume the pre-training campaign from weights/campaign/ for one piece")
    campaign.add_argument("--dir", type=Path, default=Path("weights/campaign"), help="the campaign's folder")
    campaign.add_argument("--init-checkpoint", type=Path, default=None,
                          help="start a new campaign in --dir from this checkpoint's network (the default recipe"
                               " otherwise; e.g. a narrower student's, docs/teacher.md)")
    campaign.add_argument("--total-steps", type=_positive_int, default=None,
                          help="a new campaign's schedule length in steps, fixed when it starts"
                               " (default: the default recipe's)")
    campaign.add_argument("--hours", type=float, default=2.4, help="the piece's length (default: 2.4)")
    campaign.add_argument("--checkpoint-minutes", type=float, default=20.0,
                          help="state, log line and zero-shot metrics this often (default: 20)")
    campaign.add_argument("--max-steps", type=_positive_int, default=None, help="stop after this many steps")
    campaign.add_argument("--device", default="cpu", help="cpu or cuda (a GPU burst; default: cpu)")
    campaign.add_argument("--threads", type=int, default=1, help="torch threads (default: 1; 0 leaves torch's)")
    campaign.add_argument("--workers", type=int, default=0,
                          help="data-loader processes rendering the samples (a GPU burst; default: 0, in-process)")
    campaign.add_argument("--data-root", type=Path, default=Path("runs/campaign-data"),
                          help="where the evaluation sets are generated (default: runs/campaign-data)")
    campaign.add_argument("--no-eval", action="store_true", help="log no zero-shot metrics (a dry run)")
    campaign.add_argument("--export", type=Path, default=None,
                          help="write the EMA network as a checkpoint here instead of training")
    campaign.add_argument("--release", action="store_true",
                          help="release the EMA of the committed state as the shipped weights (weights/, the"
                               " release record, params.yaml's pretrain.init_checkpoint) instead of training")
    campaign.add_argument("--weights-dir", type=Path, default=Path("weights"),
                          help="where --release writes the weights and release.json (default: weights)")
    campaign.set_defaults(run=_campaign)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; user-caused errors print one line and return exit code 2."""
    args = build_parser().parse_args(argv)
    if hasattr(args, "check_inputs"):
        args.check_inputs(args)
    try:
        args.run(args)
    except UCFNetError as exc:
        print(f"ucfnet {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:  # a file-system fault the checks above could not foresee (a full disk, say)
        print(f"ucfnet {args.command}: error: {os_error_line(exc)}", file=sys.stderr)
        return 2
    return 0


def os_error_line(exc: OSError) -> str:
    """``PATH: reason`` of a file-system error, on one line."""
    reason = exc.strerror or str(exc)
    return f"{exc.filename}: {reason}" if exc.filename else reason


if __name__ == "__main__":
    raise SystemExit(main())
