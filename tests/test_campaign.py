"""The pre-training campaign: a fixed schedule, a pure sample stream, exact resumption, refusals."""

from __future__ import annotations

import itertools
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from ucfnet.data.campaign_augment import rescale_pair
from ucfnet.data.campaign_stream import CampaignStream, step_batches
from ucfnet.errors import ConfigError
from ucfnet.io.checkpoints import load_checkpoint, save_checkpoint
from ucfnet.models import UCFNet
from ucfnet.training.campaign import (
    CampaignConfig,
    export_ema,
    lr_at,
    read_log,
    run_piece,
)

TINY = dict(total_steps=6, crop=(32, 64), batch_size=1, ema_decay=0.5, warmup_fraction=0.2)


@pytest.fixture()
def start(tmp_path: Path) -> Path:
    torch.manual_seed(0)
    save_checkpoint(tmp_path / "init.pt", stereo=UCFNet(max_disp=32, width=0.25))
    return tmp_path


def _config(**changes: object) -> CampaignConfig:
    return CampaignConfig(init_checkpoint="init.pt", **{**TINY, **changes})


def test_the_schedule_warms_up_then_decays_to_its_floor_at_the_fixed_end() -> None:
    config = CampaignConfig(total_steps=1000, peak_lr=1e-3, final_lr_fraction=0.1, warmup_fraction=0.1)
    rates = [lr_at(step, config) for step in range(1000)]
    assert rates[0] == pytest.approx(1e-5) and rates[99] == pytest.approx(1e-3)
    assert all(a >= b for a, b in itertools.pairwise(rates[100:]))
    assert rates[-1] == pytest.approx(1e-4, rel=1e-3)
    assert lr_at(5000, config) == pytest.approx(1e-4)


def test_a_sample_is_a_function_of_its_index_with_disparities_in_range() -> None:
    stream = CampaignStream((48, 96), 32.0, seed=3)
    first, again, other = stream.sample(7), stream.sample(7), stream.sample(8)
    for key in ("left", "right", "disparity"):
        assert torch.equal(first[key], again[key])
    assert not torch.equal(first["left"], other["left"])
    disparity = first["disparity"].numpy()
    assert first["left"].shape == (3, 48, 96) and disparity.shape == (48, 96)
    assert 0 < disparity.min() and disparity.max() < 32.0
    assert 0.0 <= float(first["right"].min()) and float(first["right"].max()) <= 1.0


def test_a_rescaled_pair_scales_its_disparity_with_the_horizontal_factor() -> None:
    image = np.random.default_rng(0).uniform(size=(20, 64, 3)).astype(np.float32)
    disparity = np.full((20, 64), 10.0, np.float32)
    left, right, scaled = rescale_pair(image, image, disparity, (30, 128))
    assert left.shape == right.shape == (30, 128, 3)
    assert scaled.shape == (30, 128) and np.allclose(scaled, 20.0)


def test_two_pieces_resume_to_the_same_weights_as_one(start: Path) -> None:
    run_piece(start / "one", start, budget_s=1e9, config=_config(), progress=False)
    run_piece(start / "two", start, budget_s=1e9, config=_config(), max_steps=2, progress=False)
    run_piece(start / "two", start, budget_s=1e9, progress=False)
    one, two = (torch.load(start / name / "state.pt", weights_only=True) for name in ("one", "two"))
    assert one["training"]["step"] == two["training"]["step"] == 6
    for key, value in one["stereo"]["state"].items():
        assert torch.equal(value, two["stereo"]["state"][key]), key
    for key, value in one["training"]["ema"].items():
        assert torch.equal(value, two["training"]["ema"][key]), key
    log = read_log(start / "two")
    assert [line["step"] for line in log] == [0, 2, 6] and [line["piece"] for line in log] == [1, 1, 2]
    assert all(np.isfinite(line["loss"]) for line in log[1:])


def test_a_resume_with_another_recipe_is_refused(start: Path) -> None:
    run_piece(start / "c", start, budget_s=1e9, config=_config(), max_steps=1, progress=False)
    with pytest.raises(ConfigError, match="another recipe"):
        run_piece(start / "c", start, budget_s=1e9, config=_config(peak_lr=1.0), progress=False)


def test_init_checkpoint_and_total_steps_start_a_new_campaign_and_another_start_is_refused(
        start: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    from ucfnet.cli import main

    monkeypatch.chdir(start)
    save_checkpoint(start / "other.pt", stereo=UCFNet(max_disp=32, width=0.125))
    assert main(["campaign", "--dir", "c", "--init-checkpoint", "init.pt", "--total-steps", "500", "--max-steps", "1",
                 "--no-eval", "--threads", "1"]) == 0
    recipe = json.loads((start / "c" / "config.json").read_text())
    assert recipe["init_checkpoint"] == "init.pt" and recipe["total_steps"] == 500
    assert main(["campaign", "--dir", "c", "--init-checkpoint", "other.pt", "--max-steps", "1", "--no-eval"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "another recipe" in err[0] and "c/config.json" in err[0]
    assert torch.load(start / "c" / "state.pt", weights_only=True)["training"]["step"] == 1


def test_the_exported_ema_is_a_plain_checkpoint_of_the_average(start: Path) -> None:
    run_piece(start / "c", start, budget_s=1e9, config=_config(), max_steps=3, progress=False)
    out = export_ema(start / "c", start / "ema.pt")
    exported = load_checkpoint(out)
    state = torch.load(start / "c" / "state.pt", weights_only=True)
    for key, value in state["training"]["ema"].items():
        assert torch.equal(exported.stereo.state_dict()[key], value), key
    assert exported.meta["step"] == 3
    assert json.loads((start / "c" / "config.json").read_text())["total_steps"] == 6


def test_worker_processes_render_the_same_batches_in_the_same_order() -> None:
    stream = CampaignStream((32, 64), 32.0, seed=5)
    here = list(step_batches(stream, 3, 7, 2))
    there = list(step_batches(stream, 3, 7, 2, workers=2))
    assert len(here) == len(there) == 4
    for mine, theirs in zip(here, there, strict=True):
        for key in ("left", "right", "disparity"):
            assert torch.equal(mine[key], theirs[key])


def test_a_piece_killed_between_its_two_writes_resumes_from_a_consistent_state(start: Path) -> None:
    folder = start / "c"
    run_piece(folder, start, budget_s=1e9, config=_config(), max_steps=2, progress=False)
    (folder / "optimizer.pt").rename(folder / "optimizer.next.pt")  # as if killed before the rename
    state = run_piece(folder, start, budget_s=1e9, max_steps=1, progress=False)
    assert state.step == 3 and (folder / "optimizer.pt").is_file() and not (folder / "optimizer.next.pt").exists()
    (folder / "optimizer.pt").unlink()
    with pytest.raises(ConfigError, match=r"no optimizer\.pt of step 3"):
        run_piece(folder, start, budget_s=1e9, max_steps=1, progress=False)


def test_sigterm_ends_a_piece_with_a_checkpoint_of_its_last_step(start: Path) -> None:
    folder = start / "c"
    folder.mkdir()
    (folder / "config.json").write_text(json.dumps(_config(total_steps=10_000).to_json()))
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    piece = subprocess.Popen([sys.executable, "-m", "ucfnet.cli", "campaign", "--dir", str(folder), "--no-eval"],
                             cwd=start, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    while not (folder / "log.jsonl").exists():
        assert piece.poll() is None and time.monotonic() < deadline, piece.communicate()
        time.sleep(0.2)
    time.sleep(3)
    piece.send_signal(signal.SIGTERM)
    out, err = piece.communicate(timeout=120)
    assert piece.returncode == 0, err
    last = read_log(folder)[-1]
    assert last["step"] > 0 and f"step {last['step']}, piece 1" in out
    assert torch.load(folder / "state.pt", weights_only=True)["training"]["step"] == last["step"]


def test_sigterm_during_the_last_evaluation_still_writes_its_log_line(start: Path) -> None:
    calls: list[int] = []

    def evaluator(_model: torch.nn.Module) -> dict[str, dict[str, float]]:
        calls.append(1)
        if len(calls) == 2:  # the piece's closing checkpoint, its state.pt already written
            os.kill(os.getpid(), signal.SIGTERM)
        return {"pair": {"epe": 1.0}}

    def interrupted(_signum: int, _frame: object) -> None:
        raise RuntimeError("SIGTERM reached the previous handler")

    previous = signal.signal(signal.SIGTERM, interrupted)
    try:
        state = run_piece(start / "c", start, budget_s=1e9, config=_config(), max_steps=2,
                          evaluator=evaluator, progress=False)
    finally:
        signal.signal(signal.SIGTERM, previous)
    assert len(calls) == 2 and [line["step"] for line in read_log(start / "c")] == [0, 2]
    assert torch.load(start / "c" / "state.pt", weights_only=True)["training"]["step"] == state.step == 2
