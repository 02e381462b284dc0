"""The ingest flow under Prefect's test harness: mixed inbox, idempotency, crash and rerun,
and the pipeline it starts on a throwaway DVC project whose stage depends on data/ingested."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
from prefect.artifacts import Artifact
from prefect.testing.utilities import prefect_test_harness

from flows.ingest import SUMMARY_KEY, ingest_flow
from ucfnet import ingest
from ucfnet.data.pairs import pair_id_for

OLD = time.time() - 7200
PY = sys.executable


@pytest.fixture(scope="session")
def prefect_server():
    with prefect_test_harness(server_startup_timeout=120):
        yield


def _png(path: Path, seed: int, hw: tuple[int, int] = (6, 8)) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), np.random.default_rng(seed).integers(0, 255, (*hw, 3), dtype=np.uint8))
    os.utime(path, (OLD, OLD))
    return path


def _inbox(root: Path) -> dict[str, str]:
    """Two good pairs, a corrupt image, a size mismatch, a duplicate, a bad name; name → id."""
    inbox = root / "data" / "inbox"
    ids = {}
    for k in range(2):
        left, right = _png(inbox / "left" / f"cam{k}.png", k), _png(inbox / "right" / f"cam{k}.png", 100 + k)
        ids[f"cam{k}.png"] = pair_id_for(left, right)
    (inbox / "left" / "corrupt.png").write_bytes(b"\x89PNG broken")
    os.utime(inbox / "left" / "corrupt.png", (OLD, OLD))
    _png(inbox / "right" / "corrupt.png", 7)
    _png(inbox / "left" / "wide.png", 8)
    _png(inbox / "right" / "wide.png", 9, hw=(6, 10))
    for side, seed in (("left", 0), ("right", 100)):
        _png(inbox / side / "zz_dup.png", seed)  # the same content as cam0
        _png(inbox / side / "a..b.png", seed + 50)
    return ids


def _files(folder: Path) -> list[str]:
    return sorted(p.relative_to(folder).as_posix() for p in folder.rglob("*") if p.is_file())


def test_mixed_inbox_then_idempotent(prefect_server, tmp_path: Path) -> None:
    ids = _inbox(tmp_path)
    state = ingest_flow(root=str(tmp_path), min_age_seconds=0, run_pipeline=False, return_state=True)
    summary = state.result()
    assert sorted(summary["pair_ids"]) == sorted(ids.values())
    assert summary["quarantined"] == 8 and summary["waiting"] == 0
    target = tmp_path / "data" / "ingested"
    assert _files(target) == sorted(
        ["manifest.parquet", *(f"left/{i}.png" for i in ids.values()), *(f"right/{i}.png" for i in ids.values())]
    )
    paths = ingest.IngestPaths.under(tmp_path)
    reasons = {r["inbox_file"]: r["reason"] for r in ingest.read_quarantined(paths)}
    assert "corrupt" in reasons["left/corrupt.png"]
    assert "differs" in reasons["right/wide.png"]
    assert "duplicate" in reasons["left/zz_dup.png"]
    assert "'..'" in reasons["left/a..b.png"]
    assert _files(tmp_path / "data" / "inbox") == []
    artifact = Artifact.get(SUMMARY_KEY)
    assert artifact.flow_run_id == state.state_details.flow_run_id and ids["cam1.png"] in artifact.data

    manifest = (target / "manifest.parquet").read_bytes()
    again = ingest_flow(root=str(tmp_path), min_age_seconds=0, run_pipeline=False)
    assert again["accepted"] == 0 and again["quarantined"] == 0
    assert (target / "manifest.parquet").read_bytes() == manifest


def test_crash_after_copy_then_rerun(prefect_server, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    ids = _inbox(tmp_path)

    def crash(*args, **kwargs):
        raise RuntimeError("killed between the copy and the manifest")

    with monkeypatch.context() as patch:
        patch.setattr(ingest, "append_manifest", crash)
        state = ingest_flow(root=str(tmp_path), min_age_seconds=0, run_pipeline=False, return_state=True)
    assert state.is_failed()
    target = tmp_path / "data" / "ingested"
    assert len(list((target / "left").iterdir())) == 2 and not (target / "manifest.parquet").exists()

    summary = ingest_flow(root=str(tmp_path), min_age_seconds=0, run_pipeline=False)
    assert sorted(summary["pair_ids"]) == sorted(ids.values()) and summary["recovered"] == 2
    rows = ingest.read_ingested(ingest.IngestPaths.under(tmp_path))
    assert sorted(r["pair_id"] for r in rows) == sorted(ids.values())  # none lost, none twice
    assert len(list((target / "left").iterdir())) == 2
    assert _files(tmp_path / "data" / "inbox") == []
    reasons = [r["reason"] for r in ingest.read_quarantined(ingest.IngestPaths.under(tmp_path))]
    assert sum("duplicate" in r for r in reasons) == 2  # only the real duplicate, both sides


def test_new_pairs_start_the_pipeline(prefect_server, tmp_path: Path) -> None:
    env = {**os.environ, "DVC_NO_ANALYTICS": "1"}
    subprocess.run(["git", "init", "-q"], cwd=tmp_path, check=True, env=env)
    subprocess.run([PY, "-m", "dvc", "init", "-q"], cwd=tmp_path, check=True, env=env)
    (tmp_path / "count.py").write_text(
        "import pathlib\n"
        "n = len(list(pathlib.Path('data/ingested/left').iterdir()))\n"
        "pathlib.Path('count.txt').write_text(str(n))\n"
        "open('ran.log', 'a').write('count\\n')\n"
    )
    (tmp_path / "dvc.yaml").write_text(
        f"stages:\n  count:\n    cmd: {PY} count.py\n    deps:\n      - data/ingested\n"
        "    outs:\n      - count.txt\n"
    )
    _inbox(tmp_path)
    ingest_flow(root=str(tmp_path), min_age_seconds=0, stage_retries=0)
    assert (tmp_path / "count.txt").read_text() == "2"
    summary = ingest_flow(root=str(tmp_path), min_age_seconds=0, stage_retries=0)
    assert summary["accepted"] == 0
    assert (tmp_path / "ran.log").read_text().split() == ["count"]  # nothing new: no second round
