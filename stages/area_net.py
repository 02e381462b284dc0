"""DVC stage `area_net`: the area-level uncertainty network on the source domain, stereo network frozen."""

from __future__ import annotations

from ucfnet.config import params_hash
from ucfnet.io.checkpoints import load_checkpoint, save_checkpoint
from ucfnet.io.checksums import file_checksum
from ucfnet.io.jsonio import write_json
from ucfnet.models.area.network import AreaUncertaintyNet
from ucfnet.runtime.datasets import dataset_pairs
from ucfnet.runtime.paths import METRICS, PRETRAINED_MODEL, RUNS
from ucfnet.runtime.resume import finish_training, resume_path
from ucfnet.runtime.stage import run_stage, start_stage
from ucfnet.training.area import train_area_net
from ucfnet.training.schedules import AreaSchedule, LoopOptions
from ucfnet.training.stereo import stereo_dataset


def main() -> None:
    ctx = start_stage("area_net", trains=True)
    params, area_params = ctx.params, ctx.params.area_net
    pairs = dataset_pairs(area_params.dataset, "source")
    stereo = load_checkpoint(PRETRAINED_MODEL).stereo
    stereo.set_pixel_uncertainty(params.model.pixel_uncertainty)
    area = AreaUncertaintyNet(width=params.area_model.width, disparity_scale=float(stereo.config["max_disp"]))
    schedule = AreaSchedule.from_params(area_params, len(pairs))
    out_dir = RUNS / "area_net"
    resume = resume_path(out_dir, params_hash(area_params), params_hash(params.area_model),
                         params.model.pixel_uncertainty, file_checksum(PRETRAINED_MODEL), params.common.seed)
    result = train_area_net(
        stereo, area, stereo_dataset(pairs, area_params.crop, augment=True, seed=params.common.seed), schedule,
        LoopOptions.from_params(params.common, area_params.batch_size, area_params.checkpoint_every),
        checkpoint=resume, live_dir=out_dir / "live",
    )
    save_checkpoint(out_dir / "model.pt", stereo=stereo.cpu(), area=area.cpu(),
                    meta={"stage": "area_net", "steps": result.global_step})
    write_json(METRICS / "area_net.json", {"steps": result.global_step, "final_loss": result.final_loss})
    finish_training(resume)


if __name__ == "__main__":
    run_stage(main)
