"""DVC stage `pretrain`: UCFNet on the source domain — ReLU, then Mish (switch training), then the refinement;
from a seeded network, a ucfnet checkpoint or CFNet's (``pretrain.init_format``)."""

from __future__ import annotations

from torch.utils.data import Dataset

from ucfnet.config import Params, params_hash
from ucfnet.data.generated import GeneratedStereoDataset
from ucfnet.data.pairs import StereoPair
from ucfnet.data.synthetic import SyntheticSpec
from ucfnet.errors import CheckpointError
from ucfnet.interop.cfnet import convert_cfnet_checkpoint
from ucfnet.io.checkpoints import load_checkpoint, save_checkpoint
from ucfnet.io.checksums import file_checksum
from ucfnet.io.jsonio import write_json
from ucfnet.models.stereo.network import UCFNet
from ucfnet.runtime.datasets import dataset_pairs
from ucfnet.runtime.paths import METRICS, RUNS
from ucfnet.runtime.resume import finish_training, resume_path
from ucfnet.runtime.stage import run_stage, start_stage
from ucfnet.training.schedules import LoopOptions, PretrainSchedule
from ucfnet.training.stereo import pretrain, stereo_dataset


def training_items(params: Params, pairs: list[StereoPair]) -> Dataset:
    """The fixed pairs of ``pretrain.dataset``, or fresh scenes of the source domain (``pretrain.scenes``)."""
    section = params.pretrain
    if section.scenes == "generated":
        source = SyntheticSpec.from_params(params.prepare.source)
        return GeneratedStereoDataset(source, "source", section.crop, len(pairs), augment=True,
                                      seed=params.common.seed)
    return stereo_dataset(pairs, section.crop, augment=True, seed=params.common.seed)


def initial_model(params: Params) -> UCFNet:
    """A fresh network (ReLU, for switch training), or the one in ``pretrain.init_checkpoint`` (a
    ucfnet checkpoint, or CFNet's converted with ``init_format: cfnet``), whose architecture must be
    the ``model`` section's."""
    model_params, path = params.model, params.pretrain.init_path
    wanted = {"max_disp": model_params.max_disp, "width": model_params.width,
              "cascade_planes": list(model_params.cascade_planes), "refinement": model_params.refinement}
    if path is None:
        return UCFNet(activation="relu", **wanted)
    if params.pretrain.init_format == "cfnet":
        stereo = convert_cfnet_checkpoint(path, max_disp=model_params.max_disp).network.train()
    else:
        stereo = load_checkpoint(path).stereo
    if not isinstance(stereo, UCFNet):
        raise CheckpointError(f"pretrain.init_checkpoint {path}: it holds no UCFNet stereo network")
    found = {key: list(value) if isinstance(value, tuple) else value
             for key, value in stereo.config.items() if key in wanted}
    differ = {key: (found.get(key), value) for key, value in wanted.items() if found.get(key) != value}
    if differ:
        raise CheckpointError(
            f"pretrain.init_checkpoint {path}: its network differs from params.yaml `model`: "
            + ", ".join(f"{key} {have} (model.{key} {want})" for key, (have, want) in differ.items())
            + "; set the model section to the checkpoint's architecture"
        )
    return stereo


def init_steps(params: Params) -> int:
    """The pre-training steps already in ``pretrain.init_checkpoint`` (its card's; 0 without one, and
    for CFNet's, whose steps ucfnet does not count)."""
    path = params.pretrain.init_path
    if path is None or params.pretrain.init_format == "cfnet":
        return 0
    return int(load_checkpoint(path).meta.get("steps", 0))


def main() -> None:
    ctx = start_stage("pretrain", trains=True)
    params, model_params, train_params = ctx.params, ctx.params.model, ctx.params.pretrain
    pairs = dataset_pairs(train_params.dataset, "source")
    model = initial_model(params)
    schedule = PretrainSchedule.from_params(train_params, len(pairs), refinement=model_params.refinement)
    out_dir = RUNS / "pretrain"
    resume = resume_path(out_dir, params_hash(params.model), params_hash(train_params), params.common.seed)
    result = pretrain(
        model, training_items(params, pairs), schedule,
        LoopOptions.from_params(params.common, train_params.batch_size, train_params.checkpoint_every,
                                train_params.num_workers),
        checkpoint=resume, live_dir=out_dir / "live",
    )
    before, init = init_steps(params), train_params.init_path
    save_checkpoint(out_dir / "model.pt", stereo=model.cpu(),
                    meta={"stage": "pretrain", "steps": before + result.global_step,
                          "init_format": train_params.init_format if init else "scratch"})
    write_json(METRICS / "pretrain.json", {
        "steps": result.global_step, "init_steps": before, "final_loss": result.final_loss, "n_pairs": len(pairs),
        "scenes": train_params.scenes, "init_format": train_params.init_format if init else "scratch",
        "init_sha256": None if init is None else file_checksum(init),
    })
    finish_training(resume)


if __name__ == "__main__":
    run_stage(main)
