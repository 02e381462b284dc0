"""`ucfnet infer --dataset SPEC --out DIR`: every pair's set, the run record, resuming, one-line errors."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from ucfnet.cli import main
from ucfnet.data.formats import read_pfm, write_image
from ucfnet.inference.folder import pair_folder_name
from ucfnet.io.checkpoints import save_checkpoint
from ucfnet.io.checksums import file_checksum
from ucfnet.models.area.network import AreaUncertaintyNet
from ucfnet.models.stereo.network import UCFNet

SHAPE = (37, 70)
MAPS = ("disparity.pfm", "uncertainty_pixel.pfm", "uncertainty_area.pfm")


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory: pytest.TempPathFactory) -> Path:
    torch.manual_seed(0)
    stereo = UCFNet(max_disp=32, width=0.125)
    area = AreaUncertaintyNet(width=0.125, disparity_scale=32.0)
    return save_checkpoint(tmp_path_factory.mktemp("ckpt") / "model.pt", stereo=stereo, area=area)


def _images(seed: int) -> tuple[np.ndarray, np.ndarray]:
    left = np.random.default_rng(seed).random((*SHAPE, 3), dtype=np.float32)
    return left, np.roll(left, -3, axis=1)


def _pairs_dir(folder: Path, n: int = 3) -> Path:
    for side in ("left", "right"):
        (folder / side).mkdir(parents=True)
    for index in range(n):
        left, right = _images(index)
        write_image(folder / "left" / f"frame{index}.png", left)
        write_image(folder / "right" / f"frame{index}.png", right)
    return folder


def _infer(checkpoint: Path, spec: str, out: Path) -> int:
    return main(["infer", "--checkpoint", str(checkpoint), "--dataset", spec, "--out", str(out), "--device", "cpu"])


def _pair_folders(out: Path) -> list[Path]:
    return sorted(p for p in out.iterdir() if p.is_dir() and not p.name.startswith("."))


def test_a_pairs_folder_gets_every_map_per_pair_and_one_run_record(checkpoint: Path, tmp_path: Path,
                                                                   capsys) -> None:
    out = tmp_path / "out"
    assert _infer(checkpoint, f"pairs:{_pairs_dir(tmp_path / 'cam')}", out) == 0
    assert "3 pairs written, 0 skipped" in capsys.readouterr().out
    folders = _pair_folders(out)
    assert len(folders) == 3
    for folder in folders:
        for name in MAPS:
            assert read_pfm(folder / name).shape == SHAPE, (folder, name)
        assert (folder / "disparity.png").stat().st_size > 100
        pair_record = json.loads((folder / "infer.json").read_text())
        assert pair_folder_name(pair_record["pair_id"]) == folder.name
    record = json.loads((out / "infer.json").read_text())
    assert record["model_sha256"] == file_checksum(checkpoint)
    assert record["checkpoint"] == str(checkpoint)
    assert record["dataset"].startswith("pairs:")
    assert (record["pairs"], record["pairs_written"], record["pairs_skipped"]) == (3, 3, 0)
    assert record["seconds"] > 0 and record["pairs_per_second"] > 0
    assert {entry["folder"] for entry in record["pair_folders"]} == {f.name for f in folders}
    assert {Path(entry["left"]).name for entry in record["pair_folders"]} == {f"frame{i}.png" for i in range(3)}


def test_a_second_run_skips_complete_pairs_and_redoes_a_deleted_one(checkpoint: Path, tmp_path: Path,
                                                                    capsys) -> None:
    spec, out = f"pairs:{_pairs_dir(tmp_path / 'cam')}", tmp_path / "out"
    assert _infer(checkpoint, spec, out) == 0
    first = {folder.name: (folder / "disparity.pfm").stat().st_mtime_ns for folder in _pair_folders(out)}

    assert _infer(checkpoint, spec, out) == 0
    record = json.loads((out / "infer.json").read_text())
    assert (record["pairs_written"], record["pairs_skipped"]) == (0, 3)
    assert {f.name: (f / "disparity.pfm").stat().st_mtime_ns for f in _pair_folders(out)} == first

    removed = sorted(first)[0]
    shutil.rmtree(out / removed)
    incomplete = sorted(first)[1]
    (out / incomplete / "uncertainty_area.pfm").unlink()  # a set missing a map is not complete either
    assert _infer(checkpoint, spec, out) == 0
    record = json.loads((out / "infer.json").read_text())
    assert (record["pairs_written"], record["pairs_skipped"]) == (2, 1)
    assert {e["folder"] for e in record["pair_folders"] if e["status"] == "written"} == {removed, incomplete}
    for name in MAPS:
        assert read_pfm(out / removed / name).shape == SHAPE
    assert "2 pairs written, 1 skipped" in capsys.readouterr().out.splitlines()[-1]


def test_another_checkpoint_redoes_every_pair(checkpoint: Path, tmp_path: Path) -> None:
    spec, out = f"pairs:{_pairs_dir(tmp_path / 'cam', n=2)}", tmp_path / "out"
    assert _infer(checkpoint, spec, out) == 0
    torch.manual_seed(1)
    stereo_only = save_checkpoint(tmp_path / "other.pt", stereo=UCFNet(max_disp=32, width=0.125))
    assert _infer(stereo_only, spec, out) == 0
    record = json.loads((out / "infer.json").read_text())
    assert (record["pairs_written"], record["pairs_skipped"]) == (2, 0)
    for folder in _pair_folders(out):  # no area net: no area map left over from the first checkpoint
        assert not (folder / "uncertainty_area.pfm").exists()


def test_a_middlebury_layout_works(checkpoint: Path, tmp_path: Path) -> None:
    root = tmp_path / "mb"
    for index, scene in enumerate(("Motorcycle", "Piano")):
        left, right = _images(10 + index)
        (root / scene).mkdir(parents=True)
        write_image(root / scene / "im0.png", left)
        write_image(root / scene / "im1.png", right)
    out = tmp_path / "out"
    assert _infer(checkpoint, f"middlebury:{root}", out) == 0
    record = json.loads((out / "infer.json").read_text())
    assert (record["pairs"], record["pairs_written"]) == (2, 2)
    for entry in record["pair_folders"]:
        assert read_pfm(out / entry["folder"] / "disparity.pfm").shape == SHAPE


def _one_error_line(capsys, *expected: str) -> str:
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    for text in expected:
        assert text in err, err
    return err


def test_wrong_input_is_one_error_line_naming_it(checkpoint: Path, tmp_path: Path, capsys) -> None:
    a_file = tmp_path / "a_file"
    a_file.write_text("not a folder")
    (tmp_path / "empty" / "left").mkdir(parents=True)
    (tmp_path / "empty" / "right").mkdir()
    cases = [
        ("nope:somewhere", tmp_path / "o1", ["nope:somewhere", "expected KIND:DIR"]),
        (f"pairs:{tmp_path / 'missing'}", tmp_path / "o2", ["missing", "not found"]),
        (f"pairs:{tmp_path / 'empty'}", tmp_path / "o3", ["empty", "no usable pairs"]),
        (f"pairs:{_pairs_dir(tmp_path / 'cam', n=1)}", a_file, ["a_file", "not a directory"]),
    ]
    for spec, out, expected in cases:
        assert _infer(checkpoint, spec, out) == 2, spec
        _one_error_line(capsys, "ucfnet infer: error:", *expected)
        assert not (tmp_path / "o1").exists() and not (tmp_path / "o2").exists()


def test_one_pair_or_one_dataset_exactly(checkpoint: Path, tmp_path: Path, capsys) -> None:
    left, right = _images(0)
    write_image(tmp_path / "l.png", left)
    write_image(tmp_path / "r.png", right)
    base = ["infer", "--checkpoint", str(checkpoint), "--out", str(tmp_path / "o")]
    for extra, expected in (
        ([], "give LEFT RIGHT (one pair) or --dataset SPEC"),
        ([str(tmp_path / "l.png"), "--dataset", "synthetic-target"], "not both"),
        ([str(tmp_path / "l.png")], "RIGHT is missing"),
    ):
        with pytest.raises(SystemExit) as exit_info:
            main([*base, *extra])
        assert exit_info.value.code == 2
        err = capsys.readouterr().err
        error_lines = [line for line in err.splitlines() if line.startswith("ucfnet infer: error: ")]
        assert len(error_lines) == 1 and expected in error_lines[0], err
    assert not (tmp_path / "o").exists()
    # the single-pair form is unchanged
    assert main([*base, str(tmp_path / "l.png"), str(tmp_path / "r.png"), "--device", "cpu"]) == 0
    assert read_pfm(tmp_path / "o" / "disparity.pfm").shape == SHAPE
