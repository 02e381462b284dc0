"""The one training loop: phases of Adam steps over a deterministic data stream, with resume.

A run is a list of ``Phase`` objects (which parameters to optimise, at which learning rate, with
which loss) trained one after another over one stream of items. Everything random is a function
of (seed, epoch, step, rank), so a run killed at any point and restarted from its last checkpoint
finishes with the same weights as an uninterrupted one:

* the data stream concatenates per-epoch permutations (``seeding.epoch_permutation``); global step
  ``k`` consumes stream positions ``[k·G, (k+1)·G)`` (``G`` = global batch), so a resume skips
  exactly the consumed items, also mid-epoch; under ``torchrun`` each rank takes its slice;
* the dataset is told the epoch of every item (``set_epoch``), so its augmentation depends on
  (seed, epoch, index), also inside DataLoader workers;
* the global generators are re-seeded before every step (dropout);
* the learning rate is a pure function of the step (``schedules.lr_at``);
* Adam and grad-scaler state, the step, the epoch and the RNG states go into the checkpoint's
  ``training`` dict, written atomically every ``checkpoint_every`` steps and at each phase end.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import logging
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import torch
from torch import nn
from torch.nn.parallel import DistributedDataParallel
from torch.utils.data import DataLoader, Dataset, Sampler
from torch.utils.data.dataloader import default_collate
from tqdm import tqdm

from ucfnet.errors import CheckpointError, DatasetError, UCFNetError
from ucfnet.io.checkpoints import read_checkpoint_payload, save_checkpoint
from ucfnet.runtime import seeding
from ucfnet.training import distributed
from ucfnet.training.distributed import DistributedContext
from ucfnet.training.live import TrainingLog
from ucfnet.training.schedules import LoopOptions, lr_at

log = logging.getLogger(__name__)

#: A phase's loss: (the network to call — DDP-wrapped under torchrun —, the batch on the device)
#: -> (scalar loss to minimise, named detached parts to log).
LossFn = Callable[[nn.Module, dict[str, Any]], tuple[torch.Tensor, dict[str, torch.Tensor]]]

ROLES = ("stereo", "area", "mono")
_ADAM_BETAS = (0.9, 0.999)  # the paper's Adam


class TrainingError(UCFNetError, RuntimeError):
    """Training cannot go on (a non-finite loss, or a phase with nothing to train)."""


@dataclass
class Phase:
    """One stretch of the run: ``steps`` Adam steps on ``parameters()`` of ``network``.

    Every other parameter of every network is frozen for the phase (and batch norms whose
    parameters are all frozen are put in eval mode, so their statistics stay fixed too; with
    ``batch_norm_frozen`` every batch norm is, its affine parameters still trained).
    ``prepare`` runs at the phase start and again when a run resumes inside the phase (for
    example the ReLU → Mish switch); ``after_step`` after every optimiser step (an EMA's update).
    """

    name: str
    steps: int
    lr: float
    network: nn.Module
    parameters: Callable[[], Iterable[nn.Parameter]]
    loss: LossFn
    milestones: tuple[float, ...] = ()
    gamma: float = 0.5
    prepare: Callable[[], None] | None = None
    batch_norm_frozen: bool = False
    after_step: Callable[[], None] | None = None


class Stateful(Protocol):
    """State a run carries beside its networks (an EMA teacher): saved in and restored from its checkpoint."""

    def state_dict(self) -> dict[str, Any]: ...

    def load_state_dict(self, state: dict[str, Any] | None) -> None: ...


@dataclass
class TrainResult:
    """What a run did in this process."""

    global_step: int
    resumed_from: int
    losses: list[float] = field(default_factory=list)
    checkpoint: Path | None = None

    @property
    def final_loss(self) -> float | None:
        return self.losses[-1] if self.losses else None


class _EpochIndexed(Dataset):
    """Items addressed as (epoch, index): tells the wrapped dataset its epoch before each item."""

    def __init__(self, dataset: Dataset) -> None:
        self.dataset = dataset
        self._epoch: int | None = None

    def __len__(self) -> int:
        return len(self.dataset)  # type: ignore[arg-type]

    def __getitem__(self, key: tuple[int, int]) -> Any:
        epoch, index = key
        if epoch != self._epoch and hasattr(self.dataset, "set_epoch"):
            self.dataset.set_epoch(epoch)
        self._epoch = epoch
        return self.dataset[index]


class _StreamBatches(Sampler):
    """This process's (epoch, index) keys for global steps ``[first, last)``."""

    def __init__(self, n_items: int, seed: int, batch_size: int, ctx: DistributedContext,
                 first: int, last: int) -> None:
        self.n, self.seed, self.batch_size, self.ctx = n_items, seed, batch_size, ctx
        self.first, self.last = first, last
        self._perms: dict[int, torch.Tensor] = {}

    def __len__(self) -> int:
        return self.last - self.first

    def _key(self, position: int) -> tuple[int, int]:
        epoch, offset = divmod(position, self.n)
        if epoch not in self._perms:
            self._perms = {epoch: seeding.epoch_permutation(self.seed, epoch, self.n)}
        return epoch, int(self._perms[epoch][offset])

    def __iter__(self) -> Iterator[list[tuple[int, int]]]:
        for step in range(self.first, self.last):
            yield [self._key(p) for p in distributed.shard_positions(step, self.batch_size, self.ctx)]


def set_trainable(networks: Iterable[nn.Module], trainable: Iterable[nn.Parameter],
                  batch_norm_frozen: bool = False) -> None:
    """Train exactly ``trainable``; freeze everything else, batch-norm statistics included (every
    batch norm's statistics with ``batch_norm_frozen``)."""
    chosen = {id(p) for p in trainable}
    for net in networks:
        for p in net.parameters():
            p.requires_grad_(id(p) in chosen)
        net.train(any(p.requires_grad for p in net.parameters()))
        for module in net.modules():
            own = list(module.parameters(recurse=False))
            frozen = batch_norm_frozen or (bool(own) and not any(p.requires_grad for p in own))
            if frozen and getattr(module, "track_running_stats", False):
                module.eval()


def _unique(params: Iterable[nn.Parameter]) -> list[nn.Parameter]:
    seen: set[int] = set()
    out = []
    for p in params:
        if id(p) not in seen:
            seen.add(id(p))
            out.append(p)
    return out


def _to_device(batch: Any, device: torch.device) -> Any:
    if isinstance(batch, torch.Tensor):
        return batch.to(device, non_blocking=True)
    if isinstance(batch, Mapping):
        return {k: _to_device(v, device) for k, v in batch.items()}
    if isinstance(batch, (list, tuple)):
        return type(batch)(_to_device(v, device) for v in batch)
    return batch


def _fingerprint(phases: Sequence[Phase], options: LoopOptions, global_batch: int, n_items: int,
                 extra: Mapping[str, Any] | None) -> str:
    """What must match for a checkpoint to be resumable by this run."""
    spec = {
        "phases": [[p.name, p.steps, p.lr, list(p.milestones), p.gamma] for p in phases],
        "seed": options.seed, "global_batch": global_batch, "n_items": n_items,
        "extra": dict(extra or {}),
    }
    return hashlib.sha256(json.dumps(spec, sort_keys=True, default=str).encode()).hexdigest()[:16]


class _Checkpointer:
    """Writes (rank 0) and reads the resume checkpoint of a run."""

    def __init__(self, path: Path | None, networks: Mapping[str, nn.Module], fingerprint: str,
                 meta: Mapping[str, Any], ctx: DistributedContext, extra_state: Mapping[str, Stateful]) -> None:
        self.path, self.networks, self.fingerprint = path, networks, fingerprint
        self.meta, self.ctx, self.extra_state = meta, ctx, extra_state

    def load(self) -> dict[str, Any] | None:
        """Restore the networks from the checkpoint and return its training state (None: fresh run)."""
        if self.path is None or not self.path.is_file():
            return None
        payload = read_checkpoint_payload(self.path)
        training = payload.get("training")
        if not isinstance(training, dict) or "global_step" not in training:
            raise CheckpointError(f"checkpoint {self.path} holds no training state; it cannot be resumed")
        if training.get("fingerprint") != self.fingerprint:
            raise CheckpointError(
                f"checkpoint {self.path} was written by a run with another schedule, seed, batch or "
                "dataset; delete it (or use another checkpoint path) to start afresh"
            )
        for role, net in self.networks.items():
            self._restore(role, net, payload.get(role))
        for name, holder in self.extra_state.items():
            holder.load_state_dict((training.get("extra_state") or {}).get(name))
        seeding.restore_rng_state(training["rng"])
        return training

    def _restore(self, role: str, net: nn.Module, entry: dict[str, Any] | None) -> None:
        saved = dict((entry or {}).get("config") or {})
        # Switch training changes the activation mid-run; every other constructor argument must match.
        activation = saved.get("activation")
        if activation not in (None, net.config.get("activation")) and hasattr(net, "set_activation"):
            net.set_activation(activation)
        if entry is None:
            raise CheckpointError(f"checkpoint {self.path}: it holds no {role} network to resume")
        if saved != net.config:
            differing = sorted(set(saved) | set(net.config), key=str)
            changes = ", ".join(f"{key} (saved {saved.get(key)!r}, this run {net.config.get(key)!r})"
                                for key in differing if saved.get(key) != net.config.get(key))
            raise CheckpointError(f"checkpoint {self.path}: the {role} network was built with another {changes}")
        net.load_state_dict(entry["state"])

    def save(self, training: dict[str, Any]) -> None:
        if self.path is None or not self.ctx.is_main:
            return
        nets = {role: self.networks.get(role) for role in ROLES}
        meta = {**self.meta, "step": training["global_step"], "epoch": training["epoch"]}
        extra = {name: holder.state_dict() for name, holder in self.extra_state.items()}
        if extra:
            training = {**training, "extra_state": extra}
        save_checkpoint(self.path, **nets, meta=meta, training=training)


def train(
    networks: Mapping[str, nn.Module],
    phases: Sequence[Phase],
    dataset: Dataset,
    options: LoopOptions,
    *,
    checkpoint: str | Path | None = None,
    live_dir: str | Path | None = None,
    meta: Mapping[str, Any] | None = None,
    fingerprint: Mapping[str, Any] | None = None,
    description: str = "train",
    extra_state: Mapping[str, Stateful] | None = None,
) -> TrainResult:
    """Run ``phases`` in order over ``dataset``; resume from ``checkpoint`` when it exists.

    ``networks`` maps checkpoint roles (``stereo``, ``area``, ``mono``) to the networks; they are
    moved to the device, trained in place and returned in eval mode. ``checkpoint`` is the resume file (rewritten every
    ``options.checkpoint_every`` steps and at every phase end, by rank 0 only); ``live_dir`` the
    DVCLive directory for the per-step ``loss`` / ``lr`` curves; ``fingerprint`` extra settings
    that a resumed run must share (loss weights, δ, …); ``extra_state`` what else the checkpoint carries
    and a resume restores, by name (an EMA teacher).
    """
    unknown = set(networks) - set(ROLES)
    if unknown:
        raise ValueError(f"networks: unknown roles {sorted(unknown)}; expected some of {ROLES}")
    n_items = len(dataset)  # type: ignore[arg-type]
    if n_items == 0:
        raise DatasetError(f"{description}: the training dataset is empty; expected at least one item")

    ctx, device = distributed.setup(options.device)
    seeding.seed_everything(options.seed, options.deterministic)
    for net in networks.values():
        net.to(device)
    global_batch = options.batch_size * ctx.world_size
    total = sum(p.steps for p in phases)
    ckpt = _Checkpointer(Path(checkpoint) if checkpoint else None, networks,
                         _fingerprint(phases, options, global_batch, n_items, fingerprint),
                         {"stage": description, **(meta or {})}, ctx, extra_state or {})
    state = ckpt.load()
    start = int(state["global_step"]) if state else 0
    result = TrainResult(global_step=start, resumed_from=start, checkpoint=ckpt.path)
    if start:
        log.info("%s: resumed from step %d of %d (%s)", description, start, total, ckpt.path)
    if start >= total:
        if live_dir is not None and ctx.is_main:
            Path(live_dir).mkdir(parents=True, exist_ok=True)  # zero steps (shipped weights): DVC's out still exists
        _release(networks.values())
        return result

    run = _Run(networks, dataset, options, ctx, device, ckpt, TrainingLog(
        live_dir if ctx.is_main else None, resume_step=start), result, description, total)
    phase_start = 0
    try:
        for index, phase in enumerate(phases):
            phase_end = phase_start + phase.steps
            if phase.steps > 0 and start < phase_end:
                inside = state is not None and phase_start < start and state.get("phase_index") == index
                run.phase(phase, index, max(start, phase_start), phase_start, state if inside else None)
            phase_start = phase_end
    finally:
        run.log.close()
    _release(networks.values())
    distributed.barrier(ctx)
    return result


def _release(networks: Iterable[nn.Module]) -> None:
    """Hand the networks back unfrozen and in eval mode, ready for inference or another stage."""
    for net in networks:
        net.requires_grad_(True)
        net.eval()


class _Run:
    """The state shared by the phases of one run."""

    def __init__(self, networks: Mapping[str, nn.Module], dataset: Dataset, options: LoopOptions,
                 ctx: DistributedContext, device: torch.device, ckpt: _Checkpointer, log: TrainingLog,
                 result: TrainResult, description: str, total: int) -> None:
        self.networks, self.dataset, self.options = networks, dataset, options
        self.ctx, self.device, self.ckpt, self.log = ctx, device, ckpt, log
        self.result, self.description, self.total = result, description, total
        self.n_items = len(dataset)  # type: ignore[arg-type]
        self.global_batch = options.batch_size * ctx.world_size
        self.amp = options.amp and device.type == "cuda"
        # bf16 needs no loss scaling; fp16 (older GPUs) does.
        self.amp_dtype = torch.bfloat16 if self.amp and torch.cuda.is_bf16_supported() else torch.float16
        self.scaler = torch.amp.GradScaler("cuda", enabled=self.amp and self.amp_dtype == torch.float16)

    def phase(self, phase: Phase, index: int, first: int, phase_start: int,
              resume_state: dict[str, Any] | None) -> None:
        """Global steps ``[first, phase_start + phase.steps)`` of ``phase``."""
        if phase.prepare is not None:
            phase.prepare()
        params = _unique(phase.parameters())
        if not params:
            raise TrainingError(f"{self.description}: phase {phase.name!r} has no parameters to train")
        set_trainable(self.networks.values(), params, phase.batch_norm_frozen)
        optimizer = torch.optim.Adam(params, lr=phase.lr, betas=_ADAM_BETAS)
        if resume_state is not None:
            optimizer.load_state_dict(resume_state["optimizer"])
            if resume_state.get("scaler"):
                self.scaler.load_state_dict(resume_state["scaler"])
        model: nn.Module = phase.network
        if self.ctx.enabled:
            model = DistributedDataParallel(
                phase.network, device_ids=[self.device] if self.device.type == "cuda" else None)

        phase_end = phase_start + phase.steps
        sampler = _StreamBatches(self.n_items, self.options.seed, self.options.batch_size, self.ctx,
                                 first, phase_end)
        loader = DataLoader(_EpochIndexed(self.dataset), batch_sampler=sampler,
                            num_workers=self.options.num_workers, collate_fn=default_collate,
                            pin_memory=self.device.type == "cuda")
        quiet = not (self.options.progress and self.ctx.is_main)
        bar = tqdm(total=phase.steps, initial=first - phase_start, desc=f"{self.description}:{phase.name}",
                   unit="step", dynamic_ncols=True, disable=True if quiet else None)
        batches = iter(loader)
        try:
            for step in range(first, phase_end):
                lr = lr_at(step - phase_start, phase.lr, phase.steps, phase.milestones, phase.gamma)
                for group in optimizer.param_groups:
                    group["lr"] = lr
                seeding.seed_step(self.options.seed, step, self.ctx.rank)
                metrics = self._step(phase, model, optimizer, next(batches), step)
                metrics["lr"] = lr
                self.result.losses.append(metrics["loss"])
                self.result.global_step = step + 1
                self.log.log(step, metrics)
                bar.set_postfix(loss=f"{metrics['loss']:.4f}", lr=f"{lr:.2e}", refresh=False)
                bar.update(1)
                done = step + 1
                if done % self.options.checkpoint_every == 0 or done == phase_end:
                    self._save(done, index, phase, optimizer)
        finally:
            bar.close()

    def _step(self, phase: Phase, model: nn.Module, optimizer: torch.optim.Optimizer, batch: Any,
              step: int) -> dict[str, float]:
        """Forward, loss, backward, Adam; the loss and its parts averaged over processes."""
        batch = _to_device(batch, self.device)
        autocast = torch.autocast("cuda", dtype=self.amp_dtype) if self.amp else contextlib.nullcontext()
        with autocast:
            loss, parts = phase.loss(model, batch)
        if not torch.isfinite(loss):
            raise TrainingError(
                f"{self.description}: phase {phase.name!r} step {step}: the loss is {loss.item()} "
                "(lower the learning rate or check the labels)"
            )
        optimizer.zero_grad(set_to_none=True)
        self.scaler.scale(loss).backward()
        self.scaler.step(optimizer)
        self.scaler.update()
        if phase.after_step is not None:
            phase.after_step()
        values = torch.stack([loss.detach().float(), *(v.detach().float() for v in parts.values())])
        values = distributed.mean_across(values, self.ctx).tolist()
        return dict(zip(["loss", *parts], values))

    def _save(self, done: int, index: int, phase: Phase, optimizer: torch.optim.Optimizer) -> None:
        self.ckpt.save({
            "global_step": done, "total_steps": self.total, "phase_index": index, "phase": phase.name,
            "epoch": done * self.global_batch // self.n_items, "optimizer": optimizer.state_dict(),
            "scaler": self.scaler.state_dict() if self.scaler.is_enabled() else None,
            "rng": seeding.capture_rng_state(), "fingerprint": self.ckpt.fingerprint,
            "world_size": self.ctx.world_size, "complete": done == self.total,
        })
        self.log.flush()
