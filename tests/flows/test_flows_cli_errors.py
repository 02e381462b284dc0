"""The flows' command lines end a user's error on one line, exit 2, before any server starts."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from flows import ingest, pipeline

REPO = Path(__file__).resolve().parents[2]


def _ends_in_one_line(capsys: pytest.CaptureFixture[str], main, argv: list[str]) -> str:
    with pytest.raises(SystemExit) as ended:
        main(argv)
    assert ended.value.code == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err, err
    return err.splitlines()[-1]


def test_the_pipeline_refuses_a_folder_that_is_not_a_dvc_project(tmp_path: Path, capsys) -> None:
    line = _ends_in_one_line(capsys, pipeline.main, ["--root", str(tmp_path)])
    assert line.endswith(f"argument --root: {tmp_path}: not a DVC project (no dvc.yaml there)"), line
    assert list(tmp_path.iterdir()) == []


def test_a_params_typo_is_one_line_naming_the_key_before_any_server(tmp_path: Path, capsys) -> None:
    params = yaml.safe_load((REPO / "params.yaml").read_text())
    params["pretrain"]["crop_size"] = params["pretrain"].pop("crop")
    (tmp_path / "params.yaml").write_text(yaml.safe_dump(params))
    (tmp_path / "dvc.yaml").write_text("stages: {}\n")
    line = _ends_in_one_line(capsys, pipeline.main, ["--root", str(tmp_path)])
    assert line.startswith("pipeline.py: error: ") and "crop_size" in line, line
    assert sorted(p.name for p in tmp_path.iterdir()) == ["dvc.yaml", "params.yaml"]


def test_ingest_refuses_an_empty_folder_and_creates_nothing_there(tmp_path: Path, capsys) -> None:
    line = _ends_in_one_line(capsys, ingest.main, ["--root", str(tmp_path), "--no-pipeline"])
    assert line.endswith(f"{tmp_path}: not a project to ingest into (no dvc.yaml and no data/inbox)"), line
    assert list(tmp_path.iterdir()) == []


def test_a_read_only_checkout_is_one_line_before_any_server(tmp_path: Path, capsys, monkeypatch) -> None:
    """As root, permission bits do not stop a write: the check creates a file, so a read-only mount
    (EROFS) is what it meets; here the file creation is made to fail as on such a mount."""
    import errno
    import tempfile

    (tmp_path / "data" / "inbox").mkdir(parents=True)

    def read_only(*args, **kwargs):
        raise OSError(errno.EROFS, "Read-only file system")

    monkeypatch.setattr(tempfile, "TemporaryFile", read_only)
    line = _ends_in_one_line(capsys, ingest.main, ["--root", str(tmp_path), "--no-pipeline"])
    assert line == (f"ingest.py: error: {tmp_path / 'data'}: cannot write here (Read-only file system); the flow"
                    " writes its records and outputs in the project"), line


def test_a_failed_dvc_add_is_the_reason_on_the_last_line_and_no_traceback(tmp_path: Path) -> None:
    """A project whose DVC cannot add (no git repository): the ingest's own reason ends the command."""
    import os
    import subprocess
    import sys
    import time

    import cv2
    import numpy as np

    root = tmp_path / "project"
    for side, seed in (("left", 1), ("right", 2)):
        path = root / "data" / "inbox" / side / "a.png"
        path.parent.mkdir(parents=True)
        cv2.imwrite(str(path), np.random.default_rng(seed).integers(0, 255, (40, 64, 3), dtype=np.uint8))
        os.utime(path, (time.time() - 7200,) * 2)
    (root / "dvc.yaml").write_text("stages: {}\n")
    (root / ".dvc").mkdir()
    env = {k: v for k, v in os.environ.items() if not k.startswith("PREFECT_")}
    env.update(PREFECT_HOME=str(tmp_path / "prefect"), OMP_NUM_THREADS="1", PYTHONPATH=str(REPO))
    run = subprocess.run([sys.executable, "-m", "flows.ingest", "--root", str(root), "--no-pipeline"], cwd=REPO,
                         env=env, capture_output=True, text=True, timeout=300)
    assert run.returncode == 2, run.stderr
    assert "Traceback" not in run.stderr, run.stderr
    last = run.stderr.strip().splitlines()[-1]
    assert last.startswith("ingest.py: error: dvc add data/ingested/left") and "inbox copies are kept" in last, last
    assert sorted(p.name for p in (root / "data" / "inbox" / "left").iterdir()) == ["a.png"]
