"""DVC stage `mono_train`: a monocular depth network trained on pseudo-labels alone.

The labels are made on the mono pairs by ``mono.filter`` (null: the final round's filter) from the
final stereo model's predictions. In the default profile that is ``sgbm_area``: its disparities where
its U_area < 0.2 or where SGBM passes its left-right check and agrees with it within 1 px; in
``params/paper.yaml`` it is ``area``: its disparities where U_area < 0.2.

With ``mono.compare`` it also trains the same network, with the same schedule, on the ground truth
and on the dense unfiltered predictions (the paper's comparison), all scored on held-out images,
beside a constant depth (the pseudo-labels' median) that every trained network has to beat. With
``mono.transductive`` it trains the paper's "_full" rows too: the same labels over the held-out
images as well (still no ground truth; ``ucfnet.mono.experiment.supervision_plan``).
"""

from __future__ import annotations

import logging

from ucfnet.errors import DatasetError
from ucfnet.io.checkpoints import load_checkpoint, save_checkpoint
from ucfnet.io.jsonio import write_json
from ucfnet.models.mono import MonoDepthNet
from ucfnet.mono.experiment import (
    ConstantDepth,
    evaluate_mono,
    focal_baseline_metres,
    median_label_depth,
    supervision_plan,
    write_supervision_sets,
)
from ucfnet.mono.kinds import CONSTANT
from ucfnet.runtime.datasets import dataset_pairs
from ucfnet.runtime.paths import FINAL_MODEL, METRICS, RUNS
from ucfnet.runtime.stage import run_stage, start_stage
from ucfnet.training.mono import DepthTargets, train_mono
from ucfnet.training.schedules import LoopOptions, MonoSchedule
from ucfnet.training.stereo import stereo_dataset

log = logging.getLogger("ucfnet.stages.mono_train")


def main() -> None:
    ctx = start_stage("mono_train", trains=True)
    params, mono_params = ctx.params, ctx.params.mono
    method, threshold, density = mono_params.label_source(params.rounds[params.final_round])
    pairs = dataset_pairs(mono_params.dataset)
    train_pairs = [pair for pair in pairs if pair.split != "test"]
    test_pairs = [pair for pair in pairs if pair.split == "test"]
    if not test_pairs:
        raise DatasetError(f"mono.dataset {mono_params.dataset!r}: no held-out pair; set mono.test_pairs > 0")
    out_dir = RUNS / "mono"
    labelled = pairs if mono_params.transductive else train_pairs
    labels = write_supervision_sets(
        load_checkpoint(FINAL_MODEL, ctx.device), labelled, out_dir / "supervision",
        method=method, threshold=threshold, device=ctx.device, sgbm=params.sgbm, density=density,
    )
    focal_baseline = focal_baseline_metres(pairs)
    plan = supervision_plan(train_pairs, labels, compare=mono_params.compare,
                            transductive=mono_params.transductive, all_pairs=pairs)
    results = {}
    for supervision, (used, label_paths) in plan.items():
        if not used:
            # Every label was empty (the paper's tunnel case for all images): nothing to learn from.
            log.warning("mono (%s): no training pair has a label; skipped", supervision)
            results[supervision] = {"train_pairs": 0, "steps": 0}
            continue
        mono = MonoDepthNet(width=mono_params.width, max_depth=mono_params.max_depth)
        items = DepthTargets(
            stereo_dataset(used, mono_params.crop, augment=True, seed=params.common.seed, label_paths=label_paths),
            focal_baseline,
        )
        schedule = MonoSchedule.from_params(mono_params, len(used))
        result = train_mono(mono, items, schedule, LoopOptions.from_params(params.common, mono_params.batch_size),
                            live_dir=out_dir / "live" / supervision)
        metrics = evaluate_mono(mono.to(ctx.device), test_pairs, focal_baseline, ctx.device, mono_params.max_depth)
        results[supervision] = {**metrics, "train_pairs": len(used), "steps": result.global_step}
        name = "model.pt" if supervision == "pseudo_label" else f"model_{supervision}.pt"
        save_checkpoint(out_dir / name, stereo=None, mono=mono.cpu(), meta={"supervision": supervision})
        log.info("mono (%s): AbsRel %.3f, δ<1.25 %.3f", supervision, metrics["abs_rel"], metrics["a1"])
    train_labels = plan["pseudo_label"][1]
    if train_labels:
        depth = median_label_depth(train_labels, focal_baseline)
        metrics = evaluate_mono(ConstantDepth(depth), test_pairs, focal_baseline, ctx.device, mono_params.max_depth)
        results[CONSTANT] = {**metrics, "depth": depth}
        log.info("mono (%s %.2f m): AbsRel %.3f", CONSTANT, depth, metrics["abs_rel"])
    write_json(METRICS / "mono.json", results)


if __name__ == "__main__":
    run_stage(main)
