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
