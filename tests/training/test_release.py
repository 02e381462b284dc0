"""A release ships the EMA of the campaign's committed state, with its record, and points the default at it."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import pytest
import torch

from ucfnet.errors import ConfigError
from ucfnet.evaluation.campaign_tables import release_table
from ucfnet.io.checkpoints import load_checkpoint, save_checkpoint
from ucfnet.io.checksums import file_checksum
from ucfnet.models import UCFNet
from ucfnet.training.campaign import CampaignConfig, append_log, read_log, run_piece
from ucfnet.training.release import cut_release, read_release

PARAMS = """pretrain:
  lr: 0.001
  init_checkpoint: weights/old.pt  # where pre-training starts
area_net:
  init_checkpoint: keep/me.pt
"""


@pytest.fixture()
def campaign(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    monkeypatch.chdir(tmp_path)
    torch.manual_seed(0)
    save_checkpoint(tmp_path / "init.pt", stereo=UCFNet(max_disp=32, width=0.25), meta={"steps": 100})
    config = CampaignConfig(init_checkpoint="init.pt", total_steps=6, crop=(32, 64), batch_size=1, ema_decay=0.5,
                            warmup_fraction=0.2)
    folder = tmp_path / "campaign"
    run_piece(folder, tmp_path, budget_s=1e9, config=config, max_steps=2, progress=False)
    (tmp_path / "weights").mkdir()
    (tmp_path / "params.yaml").write_text(PARAMS)
    return folder


def test_the_release_is_the_ema_of_the_state_under_a_name_with_its_step(campaign: Path) -> None:
    record = cut_release(campaign, Path("weights"), Path("params.yaml"))
    assert record["file"] == "ucfnet-campaign-step00002-w0.25.pt" and record["step"] == 2
    shipped = Path("weights") / record["file"]
    assert record["sha256"] == file_checksum(shipped)
    state = torch.load(campaign / "state.pt", weights_only=True)["training"]["ema"]
    released = load_checkpoint(shipped)
    for key, value in released.stereo.state_dict().items():
        assert torch.equal(value, state[key]), key
    assert released.meta["campaign_step"] == 2 and released.meta["steps"] == 102
    assert read_release(Path("weights/release.json")) == record
    assert record["zero_shot"] == (read_log(campaign)[-1].get("ema") or {})
    assert "interim release at the latest committed step (2 of 6)" in record["reason"]
    # the default starts from it; the line's comment and the other sections' keys are kept
    assert Path("params.yaml").read_text() == PARAMS.replace(
        "weights/old.pt  #", f"weights/{record['file']}  #")


def test_the_card_table_names_the_file_the_step_and_why(campaign: Path) -> None:
    record = cut_release(campaign, Path("weights"), None)
    record["zero_shot"] = {"middlebury-motorcycle": {"bad2": 12.306, "epe": 1.646}}
    table = release_table(record)
    assert record["sha256"] in table and "`ucfnet campaign --release`" in table
    assert "2 of the campaign's 6" in table and "motorcycle bad-2 12.31 %" in table
    assert "synthetic target D1 —" in table
    assert release_table(None).startswith("No `weights/release.json`")


def test_a_state_without_its_log_line_is_not_released(campaign: Path) -> None:
    lines = (campaign / "log.jsonl").read_text().splitlines()
    (campaign / "log.jsonl").write_text("\n".join(lines[:-1]) + ("\n" if lines[:-1] else ""))
    with pytest.raises(ConfigError, match="log's last line is not of the state's step 2"):
        cut_release(campaign, Path("weights"), Path("params.yaml"))
    assert not list(Path("weights").iterdir()) and Path("params.yaml").read_text() == PARAMS


def test_an_uncommitted_state_is_not_released(campaign: Path) -> None:
    git = ["git", "-c", "user.email=t@t", "-c", "user.name=t"]
    subprocess.run([*git, "init", "-q"], check=True)
    subprocess.run([*git, "add", "campaign"], check=True)
    subprocess.run([*git, "commit", "-qm", "state"], check=True)
    append_log(campaign, {**read_log(campaign)[-1]})
    with pytest.raises(ConfigError, match=r"log\.jsonl differ from the last commit"):
        cut_release(campaign, Path("weights"), Path("params.yaml"))
    assert json.loads((campaign / "log.jsonl").read_text().splitlines()[-1])["step"] == 2
