"""DVC stage `area_net`: the area-level uncertainty network on the source domain, stereo network frozen."""

from __future__ import annotations

from ucfnet.checkpoints import file_checksum, load_checkpoint, save_checkpoint
from ucfnet.config import params_hash
from ucfnet.jsonio import write_json
from ucfnet.models import AreaUncertaintyNet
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
from ucfnet.training.area import train_area_net
from ucfnet.training.schedules import AreaSchedule, epochs_to_steps
from ucfnet.training.stereo import stereo_dataset

PRETRAINED = RUNS / "pretrain" / "model.pt"


def main() -> None:
    ctx = start_stage("area_net")
    params, area_params = ctx.params, ctx.params.area_net
    pairs = dataset_pairs(area_params.dataset)
    stereo = load_checkpoint(PRETRAINED).stereo
    area = AreaUncertaintyNet(width=params.area_model.width, disparity_scale=float(stereo.config["max_disp"]))
    schedule = AreaSchedule(
        steps=epochs_to_steps(area_params.epochs, len(pairs), area_params.batch_size), lr=area_params.lr,
        milestones=area_params.milestones, delta=area_params.delta, crop_hw=area_params.crop,
    )
    out_dir = RUNS / "area_net"
    resume = resume_path(out_dir, params_hash(area_params), params_hash(params.area_model),
                         file_checksum(PRETRAINED), params.common.seed)
    result = train_area_net(
        stereo, area, stereo_dataset(pairs, area_params.crop, True, params.common.seed), schedule,
        loop_options(params, area_params.batch_size, area_params.checkpoint_every),
        checkpoint=resume, live_dir=out_dir / "live",
    )
    save_checkpoint(out_dir / "model.pt", stereo=stereo.cpu(), area=area.cpu(),
                    meta={"stage": "area_net", "steps": result.global_step})
    write_json(METRICS / "area_net.json", {"steps": result.global_step, "final_loss": result.final_loss})
    finish_training(resume)


if __name__ == "__main__":
    run_stage(main)
