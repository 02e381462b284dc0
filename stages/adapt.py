"""DVC stage `adapt@rK`: fine-tune on round K's pseudo-labels — trunk, then refinement, then the area net."""

from __future__ import annotations

import logging

from ucfnet.atomic import atomic_copy
from ucfnet.checkpoints import file_checksum, load_checkpoint, save_checkpoint
from ucfnet.config import params_hash
from ucfnet.jsonio import write_json
from ucfnet.labels import usable_label_paths
from ucfnet.runtime import (
    METRICS,
    finish_training,
    loop_options,
    parse_round,
    resume_path,
    round_dir,
    run_stage,
    start_stage,
    target_pairs,
)
from ucfnet.training.schedules import AdaptSchedule, epochs_to_steps
from ucfnet.training.stereo import adapt, stereo_dataset

log = logging.getLogger("ucfnet.stages.adapt")


def main() -> None:
    round_name = parse_round(__doc__)
    ctx = start_stage(f"adapt@{round_name}")
    params, round_params = ctx.params, ctx.params.rounds[round_name]
    labels = usable_label_paths(round_dir(round_name) / "labels")
    pairs = [pair for pair in target_pairs(params) if pair.pair_id in labels]
    out_dir = round_dir(round_name)
    if not pairs:
        # Every label of the round was empty (the paper's tunnel case, for all images): nothing to
        # learn from, so the round passes its input model on unchanged rather than failing.
        log.warning("round %s: no pair has a usable pseudo-label; the model is passed on unchanged", round_name)
        (out_dir / "live").mkdir(parents=True, exist_ok=True)  # a declared (empty) output: no curve
        atomic_copy(round_params.input_model, out_dir / "model.pt")
        write_json(METRICS / "rounds" / round_name / "adapt.json", {"steps": 0, "labelled_pairs": 0})
        return
    checkpoint = load_checkpoint(round_params.input_model)
    stereo, area = checkpoint.stereo, checkpoint.area
    batch = round_params.batch_size

    def steps(epochs: int) -> int:
        return epochs_to_steps(epochs, len(pairs), batch) if epochs else 0

    schedule = AdaptSchedule(
        trunk_steps=steps(round_params.epochs),
        refine_steps=steps(round_params.refine_epochs) if stereo.config.get("refinement", True) else 0,
        area_steps=steps(round_params.area_epochs) if area is not None else 0,
        trunk_lr=round_params.lr, refine_lr=round_params.refine_lr, area_lr=round_params.area_lr,
        delta=params.area_net.delta, crop_hw=round_params.crop, stage_weights=params.pretrain.loss_weights,
    )
    resume = resume_path(out_dir, params_hash(round_params), file_checksum(round_params.input_model),
                         sorted(labels), params.common.seed)
    result = adapt(
        stereo, area, stereo_dataset(pairs, round_params.crop, True, params.common.seed, labels), schedule,
        loop_options(params, batch), checkpoint=resume, live_dir=out_dir / "live",
    )
    save_checkpoint(out_dir / "model.pt", stereo=stereo.cpu(), area=None if area is None else area.cpu(),
                    meta={"stage": f"adapt@{round_name}", "steps": result.global_step})
    write_json(METRICS / "rounds" / round_name / "adapt.json", {
        "steps": result.global_step, "final_loss": result.final_loss, "labelled_pairs": len(pairs),
    })
    finish_training(resume)


if __name__ == "__main__":
    run_stage(main)
