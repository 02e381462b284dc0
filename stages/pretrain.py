"""DVC stage `pretrain`: UCFNet on the source domain — ReLU, then Mish (switch training), then the refinement."""

from __future__ import annotations

from ucfnet.checkpoints import save_checkpoint
from ucfnet.config import params_hash
from ucfnet.jsonio import write_json
from ucfnet.models import UCFNet
from ucfnet.runtime import (
    METRICS,
    RUNS,
    dataset_pairs,
    finish_training,
    loop_options,
    resume_path,
    run_stage,
    start_stage,
)
from ucfnet.training.schedules import PretrainSchedule, epochs_to_steps
from ucfnet.training.stereo import pretrain, stereo_dataset


def main() -> None:
    ctx = start_stage("pretrain")
    params, model_params, train_params = ctx.params, ctx.params.model, ctx.params.pretrain
    pairs = dataset_pairs(train_params.dataset)
    model = UCFNet(
        max_disp=model_params.max_disp, width=model_params.width, activation="relu",
        cascade_planes=model_params.cascade_planes, refinement=model_params.refinement,
    )
    batch = train_params.batch_size

    def steps(epochs: int) -> int:
        return epochs_to_steps(epochs, len(pairs), batch) if epochs else 0

    schedule = PretrainSchedule(
        relu_steps=steps(train_params.relu_epochs), mish_steps=steps(train_params.mish_epochs),
        refine_steps=steps(train_params.refine_epochs) if model_params.refinement else 0,
        lr=train_params.lr, refine_lr=train_params.refine_lr, crop_hw=train_params.crop,
        stage_weights=train_params.loss_weights,
    )
    out_dir = RUNS / "pretrain"
    resume = resume_path(out_dir, params_hash(params.model), params_hash(train_params), params.common.seed)
    result = pretrain(
        model, stereo_dataset(pairs, train_params.crop, True, params.common.seed), schedule,
        loop_options(params, batch, train_params.checkpoint_every, train_params.num_workers),
        checkpoint=resume, live_dir=out_dir / "live",
    )
    save_checkpoint(out_dir / "model.pt", stereo=model.cpu(), meta={"stage": "pretrain", "steps": result.global_step})
    write_json(METRICS / "pretrain.json", {
        "steps": result.global_step, "final_loss": result.final_loss, "n_pairs": len(pairs),
    })
    finish_training(resume)


if __name__ == "__main__":
    run_stage(main)
