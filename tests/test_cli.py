"""The `ucfnet` console script: infer and evaluate end to end, and one-line errors."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from ucfnet.cli import main
from ucfnet.data.formats import read_pfm, write_image, write_pfm
from ucfnet.io.checkpoints import save_checkpoint
from ucfnet.models.area.network import AreaUncertaintyNet
from ucfnet.models.stereo.network import UCFNet


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory: pytest.TempPathFactory) -> Path:
    torch.manual_seed(0)
    stereo = UCFNet(max_disp=32, width=0.125)
    area = AreaUncertaintyNet(width=0.125, disparity_scale=32.0)
    return save_checkpoint(tmp_path_factory.mktemp("ckpt") / "model.pt", stereo=stereo, area=area)


def _scene(folder: Path, shape: tuple[int, int] = (37, 70)) -> None:
    rng = np.random.default_rng(0)
    left = rng.random((*shape, 3), dtype=np.float32)
    right = np.roll(left, -3, axis=1)
    folder.mkdir(parents=True)
    write_image(folder / "im0.png", left)
    write_image(folder / "im1.png", right)
    write_pfm(folder / "disp0GT.pfm", np.full(shape, 3.0, dtype=np.float32))


def test_infer_writes_every_map_at_input_resolution(checkpoint: Path, tmp_path: Path, capsys) -> None:
    _scene(tmp_path / "scene")
    out = tmp_path / "out"
    code = main(["infer", "--checkpoint", str(checkpoint), str(tmp_path / "scene" / "im0.png"),
                 str(tmp_path / "scene" / "im1.png"), "--out", str(out), "--device", "cpu"])
    assert code == 0
    for name in ("disparity.pfm", "uncertainty_pixel.pfm", "uncertainty_area.pfm"):
        assert read_pfm(out / name).shape == (37, 70), name
    assert (out / "disparity.png").stat().st_size > 100
    area = read_pfm(out / "uncertainty_area.pfm")
    assert ((area > 0) & (area < 1)).all()
    assert "disparity" in capsys.readouterr().out


def test_evaluate_prints_a_table_and_writes_json(checkpoint: Path, tmp_path: Path, capsys) -> None:
    _scene(tmp_path / "mb" / "scene")
    report = tmp_path / "metrics.json"
    code = main(["evaluate", "--checkpoint", str(checkpoint), "--dataset", f"middlebury:{tmp_path / 'mb'}",
                 "--json", str(report), "--device", "cpu"])
    assert code == 0
    metrics = json.loads(report.read_text())
    assert {"epe", "d1_all", "bad1", "bad2", "bad3", "n_pairs"} <= set(metrics)
    assert metrics["n_pairs"] == 1
    assert 0 <= metrics["bad2"] <= 100
    assert "bad" in capsys.readouterr().out.lower()


def test_user_errors_are_one_line_and_exit_2(checkpoint: Path, tmp_path: Path, capsys) -> None:
    _scene(tmp_path / "scene")
    left, right = str(tmp_path / "scene" / "im0.png"), str(tmp_path / "scene" / "im1.png")
    code = main(["infer", "--checkpoint", str(tmp_path / "missing.pt"), left, right, "--out", str(tmp_path / "o")])
    assert code == 2
    err = capsys.readouterr().err.strip()
    assert "missing.pt" in err and len(err.splitlines()) == 1
    code = main(["infer", "--checkpoint", str(checkpoint), str(tmp_path / "nope.png"), right, "--out", str(tmp_path)])
    assert code == 2
    assert "nope.png" in capsys.readouterr().err
    code = main(["evaluate", "--checkpoint", str(checkpoint), "--dataset", "nonsense:/nowhere"])
    assert code == 2
    assert "nonsense" in capsys.readouterr().err


def test_infer_into_an_existing_file_is_one_clear_error(checkpoint: Path, tmp_path: Path, capsys) -> None:
    _scene(tmp_path / "scene")
    taken = tmp_path / "taken.pfm"
    taken.write_bytes(b"keep me")
    code = main(["infer", "--checkpoint", str(checkpoint), str(tmp_path / "scene" / "im0.png"),
                 str(tmp_path / "scene" / "im1.png"), "--out", str(taken), "--device", "cpu"])
    assert code == 2
    err = capsys.readouterr().err.strip()
    assert "taken.pfm" in err and "not a directory" in err and len(err.splitlines()) == 1
    assert taken.read_bytes() == b"keep me"


def test_evaluate_without_any_valid_ground_truth_fails_and_writes_nothing(checkpoint: Path, tmp_path: Path,
                                                                          capsys) -> None:
    _scene(tmp_path / "mb" / "scene")
    write_pfm(tmp_path / "mb" / "scene" / "disp0GT.pfm", np.full((37, 70), np.inf, dtype=np.float32))
    report = tmp_path / "metrics.json"
    code = main(["evaluate", "--checkpoint", str(checkpoint), "--dataset", f"middlebury:{tmp_path / 'mb'}",
                 "--json", str(report), "--device", "cpu"])
    assert code == 2
    assert "no valid ground-truth pixel" in capsys.readouterr().err
    assert not report.exists()


@pytest.fixture
def read_only(tmp_path: Path):
    """A read-only folder: a real read-only tmpfs where the machine allows a mount, else mode 0555."""
    import os
    import subprocess

    folder = tmp_path / "ro"
    folder.mkdir()
    mounted = os.geteuid() == 0 and subprocess.run(
        ["mount", "-t", "tmpfs", "-o", "ro,size=64k", "tmpfs", str(folder)], capture_output=True).returncode == 0
    if not mounted:
        if os.geteuid() == 0:
            pytest.skip("root without mount: permissions cannot make a folder read-only")
        folder.chmod(0o555)
    yield folder
    if mounted:
        subprocess.run(["umount", str(folder)], check=True)
    else:
        folder.chmod(0o755)


def _one_error_line(capsys, *expected: str) -> str:
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    for text in expected:
        assert text in err, err
    return err


def test_file_system_faults_are_one_clear_line(checkpoint: Path, tmp_path: Path, read_only: Path, capsys) -> None:
    _scene(tmp_path / "mb" / "scene")
    left, right = str(tmp_path / "mb" / "scene" / "im0.png"), str(tmp_path / "mb" / "scene" / "im1.png")
    a_file = tmp_path / "a_file"
    a_file.write_text("x")
    infer = ["infer", "--checkpoint", str(checkpoint), left, right, "--device", "cpu", "--out"]
    evaluate = ["evaluate", "--checkpoint", str(checkpoint), "--dataset", f"middlebury:{tmp_path / 'mb'}",
                "--device", "cpu", "--json"]
    export = ["export", "--checkpoint", str(checkpoint), "--height", "37", "--width", "70"]
    cases = [
        ([*infer, str(read_only / "out")], ["ro/out", "not writable"]),
        ([*infer, str(a_file / "out")], ["a_file", "not a folder"]),
        ([*evaluate, str(read_only / "m.json")], ["ro/m.json", "not writable"]),
        ([*evaluate, str(tmp_path)], [str(tmp_path), "is a directory"]),
        ([*evaluate, str(a_file / "m.json")], ["a_file", "not a folder"]),
        ([*export, str(read_only / "m.onnx")], ["ro/m.onnx", "not writable"]),
        ([*export, str(tmp_path)], [str(tmp_path), "is a directory"]),
        (["export", "--checkpoint", str(checkpoint), "--height", "100000", "--width", "100000",
          str(tmp_path / "big.onnx")], ["--height 100000 --width 100000", "exceeds the pixel limit"]),
        (["export", "--checkpoint", str(checkpoint), "--height", "40", "--width", "64", "--check", left, right,
          str(tmp_path / "m.onnx")], ["im0.png", "70x37", "--width 64 --height 40"]),
    ]
    for argv, expected in cases:
        assert main(argv) == 2, argv
        _one_error_line(capsys, *expected)
    assert not list(read_only.iterdir()) and not (tmp_path / "m.onnx").exists()


def test_an_os_error_nothing_foresaw_is_one_line(checkpoint: Path, tmp_path: Path, capsys, monkeypatch) -> None:
    import errno

    from ucfnet.evaluation import scoring

    def full_disk(self, path):
        raise OSError(errno.ENOSPC, "No space left on device", str(path))

    _scene(tmp_path / "mb" / "scene")
    monkeypatch.setattr(scoring.EvaluationResult, "to_json", full_disk)
    code = main(["evaluate", "--checkpoint", str(checkpoint), "--dataset", f"middlebury:{tmp_path / 'mb'}",
                 "--device", "cpu", "--json", str(tmp_path / "m.json")])
    assert code == 2
    _one_error_line(capsys, "m.json: No space left on device")


def test_a_directory_given_as_an_image_is_named_a_directory(checkpoint: Path, tmp_path: Path, capsys) -> None:
    _scene(tmp_path / "scene")
    code = main(["infer", "--checkpoint", str(checkpoint), str(tmp_path / "scene"),
                 str(tmp_path / "scene" / "im1.png"), "--out", str(tmp_path / "out"), "--device", "cpu"])
    assert code == 2
    _one_error_line(capsys, "scene: is a directory")


@pytest.mark.parametrize(("scale", "expected"), [
    ("0.5", "would be 35x18 px, below the network's smallest input of 32 px a side; the smallest scale for it is"
            " 0.8649"),
    ("1e-300", "would be 1x1 px, below the network's smallest input of 32 px a side"),
])
def test_a_scale_that_shrinks_the_image_below_the_network_is_one_line(checkpoint: Path, tmp_path: Path, capsys,
                                                                      scale: str, expected: str) -> None:
    _scene(tmp_path / "scene")
    out = tmp_path / "out"
    code = main(["infer", "--checkpoint", str(checkpoint), str(tmp_path / "scene" / "im0.png"),
                 str(tmp_path / "scene" / "im1.png"), "--out", str(out), "--scale", scale, "--device", "cpu"])
    assert code == 2
    _one_error_line(capsys, f"--scale {float(scale):g}: the 70x37 image", expected)
    assert not out.exists()


def test_a_dataset_scale_below_the_network_is_one_line_for_infer_and_evaluate(checkpoint: Path, tmp_path: Path,
                                                                              capsys) -> None:
    _scene(tmp_path / "mb" / "scene")
    spec = f"middlebury:{tmp_path / 'mb'}?scale=0.0001"
    for argv in (["infer", "--dataset", spec, "--out", str(tmp_path / "out")], ["evaluate", "--dataset", spec]):
        assert main([argv[0], "--checkpoint", str(checkpoint), *argv[1:], "--device", "cpu"]) == 2
        _one_error_line(capsys, f"{spec}: the 70x37 image", "the smallest scale for it is 0.8649")
    assert not (tmp_path / "out").exists()


def test_scale_auto_is_the_pipeline_s_and_one_line_on_the_command_line(checkpoint: Path, tmp_path: Path,
                                                                       capsys) -> None:
    _scene(tmp_path / "mb" / "scene")
    spec = f"middlebury:{tmp_path / 'mb'}?scale=auto"
    for argv in (["infer", "--dataset", spec, "--out", str(tmp_path / "out")], ["evaluate", "--dataset", spec]):
        assert main([argv[0], "--checkpoint", str(checkpoint), *argv[1:], "--device", "cpu"]) == 2
        _one_error_line(capsys, f"{spec}: scale=auto is chosen by the pipeline", "?scale=0.5")
    assert not (tmp_path / "out").exists()
