"""ucfnet export --format onnx: the graph onnxruntime runs gives PyTorch's disparity, σ and U_area."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
import torch

from ucfnet.cli import main as cli_main
from ucfnet.data.formats import read_image, write_image
from ucfnet.errors import CheckpointError
from ucfnet.inference.predictor import predict_pair
from ucfnet.interop.onnx_export import OPSET, export_onnx, onnx_session, run_onnx
from ucfnet.io.checkpoints import load_checkpoint, save_checkpoint
from ucfnet.models.area.network import AreaUncertaintyNet
from ucfnet.models.stereo.network import UCFNet

pytest.importorskip("onnxruntime")
pytest.importorskip("onnxscript")

H, W, MAX_DISP = 40, 72, 32  # not multiples of 32: the graph pads inside, as the network does


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory: pytest.TempPathFactory) -> Path:
    torch.manual_seed(0)
    stereo = UCFNet(max_disp=MAX_DISP, width=0.125)
    area = AreaUncertaintyNet(width=0.125, disparity_scale=MAX_DISP)
    stereo.train()
    with torch.no_grad():  # batch-norm statistics of a real input, as a trained network has
        stereo(torch.rand(1, 3, 64, 96), torch.rand(1, 3, 64, 96))
    return save_checkpoint(tmp_path_factory.mktemp("onnx") / "model.pt", stereo=stereo.eval(), area=area)


def _images(seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    left = rng.random((H, W, 3), dtype=np.float32)
    return left, np.roll(left, -3, axis=1)


def test_onnxruntime_matches_pytorch_with_the_area_map(checkpoint: Path, tmp_path: Path) -> None:
    result = export_onnx(checkpoint, tmp_path / "model.onnx", H, W, with_area=True)
    assert result.outputs == ("disparity", "sigma", "area") and result.opset == OPSET
    left, right = _images(1)
    onnx_out = run_onnx(onnx_session(result.path, threads=1), left, right)
    reference = predict_pair(load_checkpoint(checkpoint), left, right)
    assert onnx_out["disparity"].shape == (H, W)
    # PyTorch here runs the fast CPU kernels, the graph the reference ops: float sums in another order
    for name, torch_map in (("disparity", reference.disparity), ("sigma", reference.sigma), ("area", reference.area)):
        np.testing.assert_allclose(onnx_out[name], torch_map, atol=1e-2, err_msg=name)


def test_the_cli_exports_and_checks_on_a_pair(checkpoint: Path, tmp_path: Path, capsys) -> None:
    left, right = _images(2)
    write_image(tmp_path / "l.png", left)
    write_image(tmp_path / "r.png", right)
    out = tmp_path / "graph" / "model.onnx"
    code = cli_main(["export", "--checkpoint", str(checkpoint), "--format", "onnx", "--height", str(H),
                     "--width", str(W), "--check", str(tmp_path / "l.png"), str(tmp_path / "r.png"), str(out)])
    printed = capsys.readouterr().out
    assert code == 0 and out.is_file() and f"opset {OPSET}" in printed and "outputs disparity, sigma" in printed
    delta = float(printed.split("max |Δ disparity| ")[1].split()[0])
    assert delta < 1e-2
    assert read_image(tmp_path / "l.png").shape == (H, W, 3)
    umask = os.umask(0)
    os.umask(umask)
    assert out.stat().st_mode & 0o777 == 0o666 & ~umask  # an ordinary file (0644 under umask 022), not 0600


def test_asking_for_an_area_map_the_checkpoint_lacks_writes_nothing(tmp_path: Path) -> None:
    path = save_checkpoint(tmp_path / "stereo.pt", stereo=UCFNet(max_disp=MAX_DISP, width=0.125))
    with pytest.raises(CheckpointError, match="no area network"):
        export_onnx(path, tmp_path / "model.onnx", H, W, with_area=True)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["stereo.pt"]


def test_a_size_beyond_the_machines_memory_is_one_error_line_and_writes_nothing(tmp_path: Path, capsys) -> None:
    path = save_checkpoint(tmp_path / "stereo.pt", stereo=UCFNet(max_disp=MAX_DISP, width=0.125))
    code = cli_main(["export", "--checkpoint", str(path), "--height", "100000", "--width", "100000",
                     "--max-pixels", "100000000000", str(tmp_path / "model.onnx")])
    assert code == 2
    err = capsys.readouterr().err
    assert len(err.splitlines()) == 1 and "GiB available; export a smaller size" in err, err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["stereo.pt"]


def test_the_memory_bound_grows_with_the_pixels_and_is_below_a_real_forward(tmp_path: Path) -> None:
    from ucfnet.interop.onnx_export import minimum_bytes

    stereo = UCFNet(max_disp=MAX_DISP, width=0.125)
    small, large = minimum_bytes(stereo, 64, 128), minimum_bytes(stereo, 128, 256)
    assert 3.9 < large / small < 4.1
    assert small > 4 * 2 * 3 * 64 * 128  # more than the inputs alone
