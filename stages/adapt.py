"""DVC stage `adapt@rK`: fine-tune on round K's pseudo-labels — trunk, then refinement, then the area net
(with ``source_fraction`` > 0, crops of ``pretrain.dataset`` with their ground truth mixed in)."""

from __future__ import annotations

import logging

from ucfnet.config import params_hash
from ucfnet.data.mixing import SourceMixedDataset
from ucfnet.io.atomic import atomic_copy
from ucfnet.io.checkpoints import load_checkpoint, save_checkpoint
from ucfnet.io.checksums import file_checksum
from ucfnet.io.jsonio import write_json
from ucfnet.pseudo_labels.store import usable_label_paths
from ucfnet.runtime.datasets import dataset_pairs, target_pairs
from ucfnet.runtime.paths import METRICS, round_dir
from ucfnet.runtime.resume import finish_training, resume_path
from ucfnet.runtime.stage import parse_round, run_stage, start_stage
from ucfnet.training.schedules import AdaptSchedule, LoopOptions
from ucfnet.training.stereo import adapt, round_dataset

log = logging.getLogger("ucfnet.stages.adapt")


def main() -> None:
    round_name = parse_round(__doc__)
    ctx = start_stage(f"adapt@{round_name}", trains=True)
    params, round_params = ctx.params, ctx.params.rounds[round_name]
    labels = usable_label_paths(round_dir(round_name) / "labels")
    pairs = [pair for pair in target_pairs(params) if pair.pair_id in labels]
    out_dir = round_dir(round_name)
    if not pairs:
        # Every label of the round was empty (the paper's tunnel case, for all images): nothing to
        # learn from, so the round passes its starting model on unchanged rather than failing.
        log.warning("round %s: no pair has a usable pseudo-label; the model is passed on unchanged", round_name)
        (out_dir / "live").mkdir(parents=True, exist_ok=True)  # a declared (empty) output: no curve
        atomic_copy(round_params.init_model, out_dir / "model.pt")
        write_json(METRICS / "rounds" / round_name / "adapt.json", {"steps": 0, "labelled_pairs": 0})
        return
    checkpoint = load_checkpoint(round_params.init_model)
    stereo, area = checkpoint.stereo, checkpoint.area
    source_pairs = dataset_pairs(params.pretrain.dataset, "source") if round_params.source_fraction else []
    dataset = round_dataset(round_params, pairs, labels, source_pairs=source_pairs, seed=params.common.seed)
    schedule = AdaptSchedule.from_params(
        round_params, len(dataset), area_net=params.area_net, stage_weights=params.pretrain.loss_weights,
        refinement=stereo.config.get("refinement", True), has_area=area is not None,
    )
    resume = resume_path(out_dir, params_hash(round_params), file_checksum(round_params.init_model),
                         sorted(labels), params.common.seed)
    result = adapt(
        stereo, area, dataset, schedule, LoopOptions.from_params(params.common, round_params.batch_size),
        checkpoint=resume, live_dir=out_dir / "live",
    )
    save_checkpoint(out_dir / "model.pt", stereo=stereo.cpu(), area=None if area is None else area.cpu(),
                    meta={"stage": f"adapt@{round_name}", "steps": result.global_step})
    write_json(METRICS / "rounds" / round_name / "adapt.json", {
        "steps": result.global_step, "final_loss": result.final_loss, "labelled_pairs": len(pairs),
        **({"source_items_per_epoch": dataset.n_source} if isinstance(dataset, SourceMixedDataset) else {}),
    })
    finish_training(resume)


if __name__ == "__main__":
    run_stage(main)
