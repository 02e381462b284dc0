"""The pre-training campaign: one long run, in pieces, that resumes from committed state.

A campaign lives in one folder (``weights/campaign/``):

* ``config.json`` — the recipe, fixed when the campaign starts (a resume with another recipe is
  refused): crop, batch, schedule, EMA, seed, the network it starts from;
* ``state.pt`` — the latest state, one ``weights_only`` file: weights, their EMA, the AdamW state,
  the step (which is also the data position: :class:`~ucfnet.data.campaign_stream.CampaignStream`
  is a pure function of the sample index), torch's RNG, the wall time so far;
* ``log.jsonl`` — one line per checkpoint: step, wall time, piece, machine, losses, learning rate,
  and the EMA's zero-shot metrics on the evaluation sets.

The learning rate is a pure function of the step (linear warm-up, then a cosine to its floor at
``total_steps``, fixed in advance), so a resumed piece continues on exactly the same curve. The
loss is the pre-training's smooth-L1 on every stage output, refined included (the paper trains the
refinement alone afterwards; here all modules train together, in Mish; a documented deviation).
Gradients are clipped by their global norm. The EMA of the weights is what ships
(:func:`export_ema`).
"""

from __future__ import annotations

import contextlib
import json
import logging
import math
import os
import platform
import signal
import socket
import threading
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import torch
from torch import nn

from ucfnet.data.campaign_stream import CampaignStream, step_batches
from ucfnet.errors import ConfigError
from ucfnet.io.atomic import atomic_path
from ucfnet.io.checkpoints import load_checkpoint, save_checkpoint
from ucfnet.training.ema import Ema
from ucfnet.training.stereo import stage_loss

log = logging.getLogger("ucfnet.training.campaign")

STATE_FILE = "state.pt"
#: the AdamW state, a file of its own so that each stays under the GPU burst's 16 MiB a file;
#: written as OPTIMIZER_NEXT first, renamed once ``state.pt`` of the same step is in place
OPTIMIZER_FILE = "optimizer.pt"
OPTIMIZER_NEXT = "optimizer.next.pt"
CONFIG_FILE = "config.json"
LOG_FILE = "log.jsonl"


@dataclass(frozen=True)
class CampaignConfig:
    """The recipe of a campaign (``config.json``)."""

    init_checkpoint: str | None = "weights/ucfnet-synthetic-w0.25.pt"
    total_steps: int = 30000
    crop: tuple[int, int] = (192, 384)
    batch_size: int = 2
    peak_lr: float = 4e-4
    final_lr_fraction: float = 0.02
    warmup_fraction: float = 0.02
    weight_decay: float = 1e-5
    clip_norm: float = 1.0
    ema_decay: float = 0.999
    seed: int = 0
    loss_weights: Mapping[str, float] = field(
        default_factory=lambda: {"stage3": 0.5, "stage2": 0.7, "stage1": 1.0, "refined": 1.0})
    eval_sets: tuple[str, ...] = ("synthetic-target", "synthetic-holdout", "middlebury-motorcycle")

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> CampaignConfig:
        """The recipe of a ``config.json`` (unknown keys refused)."""
        unknown = sorted(set(data) - set(cls.__dataclass_fields__))
        if unknown:
            raise ConfigError(f"campaign config: unknown key(s) {unknown}")
        values = dict(data)
        for key in ("crop", "eval_sets"):
            if key in values:
                values[key] = tuple(values[key])
        return cls(**values)

    def to_json(self) -> dict[str, Any]:
        """The recipe as JSON-ready values."""
        values = asdict(self)
        values["crop"] = list(self.crop)
        values["eval_sets"] = list(self.eval_sets)
        values["loss_weights"] = dict(self.loss_weights)
        return values


def lr_at(step: int, config: CampaignConfig) -> float:
    """Learning rate of optimiser step ``step`` (0-based): linear warm-up, cosine to the floor."""
    warmup = max(1, round(config.warmup_fraction * config.total_steps))
    if step < warmup:
        return config.peak_lr * (step + 1) / warmup
    progress = min(1.0, (step - warmup) / max(1, config.total_steps - warmup))
    floor = config.peak_lr * config.final_lr_fraction
    return floor + (config.peak_lr - floor) * 0.5 * (1.0 + math.cos(math.pi * progress))


def code_version() -> str | None:
    """The commit the piece runs (None outside a git checkout)."""
    import subprocess

    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                              check=True, timeout=10).stdout.strip() or None
    except (OSError, subprocess.SubprocessError):
        return None


def machine() -> str:
    """Where a piece ran: host, CPU model, torch threads (or the GPU)."""
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as handle:
            cpu = next((line.split(":", 1)[1].strip() for line in handle if line.startswith("model name")), cpu)
    except OSError:
        pass
    return f"{socket.gethostname()} | {cpu} | {torch.get_num_threads()} threads"


@dataclass
class CampaignState:
    """Everything a resumed piece continues from."""

    model: nn.Module
    ema: Ema
    optimizer: torch.optim.Optimizer
    step: int = 0
    wall_s: float = 0.0
    pieces: int = 0


def _build_model(config: CampaignConfig, root: Path) -> nn.Module:
    if config.init_checkpoint is None:
        raise ConfigError("campaign: init_checkpoint is null; a campaign starts from a checkpoint's network")
    model = load_checkpoint(root / config.init_checkpoint).stereo
    if model is None:
        raise ConfigError(f"campaign: {config.init_checkpoint} holds no stereo network")
    model.set_activation("mish")
    return model


def _optimizer(model: nn.Module, config: CampaignConfig) -> torch.optim.Optimizer:
    return torch.optim.AdamW(model.parameters(), lr=config.peak_lr, weight_decay=config.weight_decay)


def read_config(folder: Path) -> CampaignConfig:
    """The campaign's recipe from ``folder/config.json``."""
    path = folder / CONFIG_FILE
    try:
        return CampaignConfig.from_json(json.loads(path.read_text()))
    except (OSError, json.JSONDecodeError, TypeError) as exc:
        raise ConfigError(f"{path}: not a campaign config ({exc})") from exc


def start_or_resume(folder: Path, root: Path, config: CampaignConfig | None = None,
                    device: torch.device | str = "cpu") -> tuple[CampaignConfig, CampaignState]:
    """Load the campaign of ``folder`` (or start it with ``config`` when the folder holds none)."""
    folder.mkdir(parents=True, exist_ok=True)
    if (folder / CONFIG_FILE).is_file():
        saved = read_config(folder)
        if config is not None and config != saved:
            raise ConfigError(f"{folder / CONFIG_FILE}: the campaign was started with another recipe; "
                              "resume it as it is or start a new campaign in another folder")
        config = saved
    elif config is None:
        config = CampaignConfig()
    if (folder / STATE_FILE).is_file():
        checkpoint = load_checkpoint(folder / STATE_FILE, device)
        model = checkpoint.stereo
        training = checkpoint.training or {}
        ema = Ema(model, config.ema_decay)
        ema.state = {k: v.to(device) for k, v in training["ema"].items()}
        optimizer = _optimizer(model, config)
        optimizer.load_state_dict(training["optimizer"] if "optimizer" in training
                                  else _optimizer_state(folder, int(training["step"])))
        if "torch_rng" in training:
            torch.set_rng_state(training["torch_rng"])
        state = CampaignState(model, ema, optimizer, int(training["step"]), float(training["wall_s"]),
                              int(training["pieces"]))
    else:
        model = _build_model(config, root).to(device)
        state = CampaignState(model, Ema(model, config.ema_decay), _optimizer(model, config))
        with atomic_path(folder / CONFIG_FILE) as tmp:
            tmp.write_text(json.dumps(config.to_json(), indent=2) + "\n")
    return config, state


def _optimizer_state(folder: Path, step: int) -> dict[str, Any]:
    """The AdamW state saved with ``state.pt``'s ``step`` (a piece killed between the two writes
    left it as :data:`OPTIMIZER_NEXT`)."""
    for name in (OPTIMIZER_NEXT, OPTIMIZER_FILE):
        path = folder / name
        if path.is_file():
            payload = torch.load(path, map_location="cpu", weights_only=True)
            if int(payload["step"]) == step:
                return payload["optimizer"]
    raise ConfigError(f"{folder}: no {OPTIMIZER_FILE} of step {step}, the step of {STATE_FILE}; "
                      "the campaign's state is incomplete (restore the folder from git)")


def save_state(folder: Path, config: CampaignConfig, state: CampaignState) -> None:
    """Write the optimizer's state, then ``state.pt``, each atomically: a piece killed at any point
    leaves a state that resumes (the previous one, or the new one)."""
    with atomic_path(folder / OPTIMIZER_NEXT) as tmp, open(tmp, "wb") as handle:
        torch.save({"step": state.step, "optimizer": state.optimizer.state_dict()}, handle)
    training = {
        "step": state.step, "wall_s": state.wall_s, "pieces": state.pieces,
        "ema": {k: v.detach().cpu() for k, v in state.ema.state.items()},
        "torch_rng": torch.get_rng_state(),
    }
    save_checkpoint(folder / STATE_FILE, stereo=state.model,
                    meta={"stage": "campaign", "step": state.step, "config": config.to_json()}, training=training)
    os.replace(folder / OPTIMIZER_NEXT, folder / OPTIMIZER_FILE)


def ema_model(state: CampaignState) -> nn.Module:
    """A copy of the network holding the EMA weights, in eval mode."""
    model = type(state.model)(**{k: v for k, v in state.model.config.items()})
    model.load_state_dict(state.ema.state)
    return model.to(next(state.model.parameters()).device).eval()


def export_ema(folder: Path, out: Path, device: torch.device | str = "cpu") -> Path:
    """Write the campaign's EMA network as a plain checkpoint (the shipped weights)."""
    config, state = start_or_resume(folder, Path("."), device=device)
    return save_checkpoint(out, stereo=ema_model(state).cpu(),
                           meta={"stage": "campaign", "step": state.step, "pieces": state.pieces,
                                 "wall_s": round(state.wall_s, 1), "config": config.to_json()})


Evaluator = Callable[[nn.Module], Mapping[str, Mapping[str, float]]]


def append_log(folder: Path, record: Mapping[str, Any]) -> None:
    """Append one line to ``log.jsonl`` (flushed and synced)."""
    with open(folder / LOG_FILE, "a", encoding="utf-8") as handle:
        handle.write(json.dumps(record, sort_keys=True) + "\n")
        handle.flush()
        os.fsync(handle.fileno())


def read_log(folder: Path) -> list[dict[str, Any]]:
    """Every line of ``log.jsonl`` (none when the campaign has not logged yet)."""
    path = folder / LOG_FILE
    if not path.is_file():
        return []
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def run_piece(folder: Path, root: Path, *, budget_s: float, checkpoint_s: float = 1200.0,
              device: torch.device | str = "cpu", evaluator: Evaluator | None = None,
              max_steps: int | None = None, config: CampaignConfig | None = None,
              progress: bool = True, workers: int = 0) -> CampaignState:
    """Train one piece of the campaign: until ``budget_s`` seconds pass, ``max_steps`` steps are
    done, SIGTERM arrives, or the campaign ends; checkpoint (state, log line) every ``checkpoint_s``
    seconds and at the end.

    ``workers`` > 0 renders the samples in that many data-loader processes (a GPU burst, where
    the rendering would otherwise be the step); the batches are the same either way."""
    config, state = start_or_resume(folder, root, config, device)
    state.pieces += 1
    stream = CampaignStream(tuple(config.crop), float(state.model.config["max_disp"]), config.seed)
    loss_fn = stage_loss(config.loss_weights, state.model.config["max_disp"])
    state.model.train()
    started = time.monotonic()
    last_checkpoint = started
    wall_at_start = state.wall_s
    first_step = state.step
    code = code_version()  # the commit this piece runs, read before any later commit moves HEAD
    losses: list[float] = []
    parts: dict[str, list[float]] = {}

    def checkpoint() -> None:
        state.wall_s = wall_at_start + (time.monotonic() - started)
        save_state(folder, config, state)
        metrics = evaluator(ema_model(state)) if evaluator is not None else {}
        append_log(folder, {
            "step": state.step, "wall_s": round(state.wall_s, 1), "piece": state.pieces, "machine": machine(),
            "device": str(device), "code": code, "time": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            "lr": lr_at(max(0, state.step - 1), config),
            "loss": round(sum(losses) / len(losses), 4) if losses else None,
            "losses": {k: round(sum(v) / len(v), 4) for k, v in parts.items()},
            "steps_per_s": round((state.step - first_step) / max(1e-9, time.monotonic() - started), 4),
            "ema": metrics,
        })
        losses.clear()
        parts.clear()

    with _sigterm_stops() as stop:  # held through the last checkpoint: its log line follows its state
        if state.step == 0 and not read_log(folder):
            checkpoint()  # the starting network's zero-shot metrics: the learning curve's first point
        bar = _progress(config.total_steps, state.step, progress)
        last = config.total_steps if max_steps is None else min(config.total_steps, first_step + max_steps)
        batches = step_batches(stream, first_step, last, config.batch_size, workers)
        for batch in batches:
            if time.monotonic() - started >= budget_s or stop.is_set():
                break
            batch = {k: v.to(device, non_blocking=True) for k, v in batch.items()}
            for group in state.optimizer.param_groups:
                group["lr"] = lr_at(state.step, config)
            loss, terms = loss_fn(state.model, batch)
            state.optimizer.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(state.model.parameters(), config.clip_norm)
            state.optimizer.step()
            state.ema.update(state.model)
            state.step += 1
            losses.append(float(loss.detach()))
            for name, value in terms.items():
                parts.setdefault(name, []).append(float(value))
            if bar is not None:
                bar.update(1)
                bar.set_postfix(loss=f"{losses[-1]:.3f}")
            if time.monotonic() - last_checkpoint >= checkpoint_s:
                checkpoint()
                last_checkpoint = time.monotonic()
        if bar is not None:
            bar.close()
        checkpoint()
    return state


@contextlib.contextmanager
def _sigterm_stops() -> Iterator[threading.Event]:
    """An event that SIGTERM sets while the block runs (in the main thread; the previous handler is
    put back after): the piece then checkpoints and ends, losing no step since the last checkpoint.
    One that arrives during a checkpoint's evaluation waits for its log line."""
    stop = threading.Event()
    if threading.current_thread() is not threading.main_thread():
        yield stop
        return
    previous = signal.signal(signal.SIGTERM, lambda _signum, _frame: stop.set())
    try:
        yield stop
    finally:
        signal.signal(signal.SIGTERM, previous)


def _progress(total: int, done: int, enabled: bool) -> Any:
    if not enabled:
        return None
    from tqdm import tqdm

    return tqdm(total=total, initial=done, desc="campaign", unit="step", disable=None)


def zero_shot_evaluator(eval_sets: Sequence[str], data_root: Path, device: torch.device | str) -> Evaluator:
    """Score a network on each evaluation set (every valid GT pixel): D1, bad-2, EPE."""
    from ucfnet.evaluation.scoring import evaluate_pairs, pairs_with_ground_truth
    from ucfnet.io.checkpoints import Checkpoint

    pairs = {name: pairs_with_ground_truth(name, data_root) for name in eval_sets}

    def evaluate(model: nn.Module) -> dict[str, dict[str, float]]:
        checkpoint = Checkpoint(stereo=model)
        scores = {}
        for name, items in pairs.items():
            metrics = evaluate_pairs(checkpoint, items, torch.device(device), name, with_area=False).metrics
            scores[name] = {k: round(float(metrics[k]), 3) for k in ("d1_all", "bad2", "epe")}
        return scores

    return evaluate


def prepare_eval_data(data_root: Path, eval_sets: Sequence[str] | None = None,
                      params_path: Path = Path("params.yaml")) -> tuple[str, ...]:
    """Generate the evaluation sets under ``data_root`` (the default params' target and holdout
    domains and the motorcycle) unless they are there; returns the set names."""
    from ucfnet.config import load_params
    from ucfnet.data.prepare import prepare_builtin_datasets
    from ucfnet.data.specs import builtin_dir

    sets = tuple(eval_sets or CampaignConfig().eval_sets)
    if all(builtin_dir(name, data_root).is_dir() for name in sets):
        return sets
    prepare = load_params(params_path).prepare
    prepare_builtin_datasets(prepare.model_copy(update={"source": None}), data_root)
    return sets
