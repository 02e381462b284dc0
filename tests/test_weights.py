"""The shipped pre-trained weights: the file its card describes, a safe checkpoint, the default's network."""

from __future__ import annotations

import json
import re
from pathlib import Path

import torch
import yaml

from ucfnet.io.checkpoints import load_checkpoint
from ucfnet.io.checksums import file_checksum
from ucfnet.models.stereo.network import UCFNet

ROOT = Path(__file__).resolve().parents[1]
CARD = ROOT / "weights" / "README.md"


def _params() -> dict:
    return yaml.safe_load((ROOT / "params.yaml").read_text())


def _shipped() -> Path:
    return ROOT / _params()["pretrain"]["init_checkpoint"]


def test_the_default_starts_from_the_shipped_weights_and_dvc_tracks_them():
    params = _params()
    path = params["pretrain"]["init_checkpoint"]
    assert path.startswith("weights/") and (ROOT / path).is_file()
    stage = yaml.safe_load((ROOT / "dvc.yaml").read_text())["stages"]["pretrain"]
    assert "${pretrain.init_checkpoint}" in stage["deps"]  # DVC resolves it from params.yaml
    lock = yaml.safe_load((ROOT / "dvc.lock").read_text())["stages"]["pretrain"]
    assert path in {dep["path"] for dep in lock["deps"]}


def test_the_shipped_weights_are_the_release_of_the_campaign_at_its_logged_step():
    release = json.loads((ROOT / "weights" / "release.json").read_text())
    assert _shipped().name == release["file"] and f"step{release['step']:05d}" in release["file"]
    assert file_checksum(_shipped()) == release["sha256"]
    meta = load_checkpoint(_shipped()).meta
    assert meta["stage"] == "campaign-release" and meta["campaign_step"] == release["step"]
    lines = [json.loads(line) for line in (ROOT / "weights/campaign/log.jsonl").read_text().splitlines()]
    logged = next(line for line in lines if line["step"] == release["step"])
    assert release["zero_shot"] == logged["ema"] == meta["zero_shot"]
    assert torch.load(_shipped(), weights_only=True)["payload_sha256"]  # the whole payload is checked on load


_GENERATED = re.compile(r"<!-- generated:(\S+) .*?<!-- /generated:\1 -->", re.DOTALL)


def _without_generated_blocks(text: str) -> str:
    """``text`` with each ``ucfnet results`` block blanked, its lines kept (so line numbers hold)."""
    return _GENERATED.sub(lambda block: "\n" * block.group(0).count("\n"), text)


def test_the_users_docs_name_the_shipped_release_not_an_earlier_one():
    """A release leaves the earlier ones in ``weights/`` (their commands still run), so a doc that
    still names one would pass the doc-commands test while it points users at old weights. The lab
    notebook (``docs/results.md``) names the release each experiment ran from, on purpose, and so do
    the generated tables (a variant's row names the start it ran from; the results-tables test holds
    them to the committed metrics)."""
    shipped = _shipped().name
    docs = [ROOT / "README.md", CARD, *sorted((ROOT / "docs").glob("*.md"))]
    stale = [f"{doc.relative_to(ROOT)}:{number}: {name}"
             for doc in docs if doc.name != "results.md"
             for number, line in enumerate(_without_generated_blocks(doc.read_text()).splitlines(), 1)
             for name in re.findall(r"ucfnet-campaign-step\d+-w[\d.]+\.pt", line) if name != shipped]
    assert not stale, f"name {shipped}, the shipped release, in: " + "; ".join(stale)


def test_a_stale_release_in_prose_is_found_and_one_in_a_generated_block_is_not():
    text = ("see weights/ucfnet-campaign-step00001-w0.25.pt\n"
            "<!-- generated:x by `ucfnet results`: do not edit -->\n"
            "| from `weights/ucfnet-campaign-step00002-w0.25.pt` |\n"
            "<!-- /generated:x -->\n"
            "and weights/ucfnet-campaign-step00003-w0.25.pt\n")
    kept = _without_generated_blocks(text).splitlines()
    assert len(kept) == len(text.splitlines())
    assert "step00001" in kept[0] and "step00003" in kept[4] and "step00002" not in "".join(kept)


def test_the_card_names_the_files_sha256():
    card = CARD.read_text()
    name = _shipped().name
    match = re.search(rf"`{re.escape(name)}`.*?SHA-256 `([0-9a-f]{{64}})`", card, re.DOTALL)
    assert match, f"weights/README.md names no SHA-256 for {name}"
    assert match.group(1) == file_checksum(_shipped())


def test_the_weights_load_under_weights_only_with_the_default_models_architecture():
    torch.load(_shipped(), map_location="cpu", weights_only=True)  # no arbitrary object unpickled
    stereo = load_checkpoint(_shipped()).stereo
    assert isinstance(stereo, UCFNet)
    model = _params()["model"]
    for key in ("max_disp", "width", "refinement"):
        assert stereo.config[key] == model[key], key
    assert list(stereo.config["cascade_planes"]) == list(model["cascade_planes"])
    assert stereo.config["activation"] == "mish"  # switch training ended on Mish
