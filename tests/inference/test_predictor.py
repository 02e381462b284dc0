"""Prediction of one pair and of a pair list (the prediction store), `ucfnet infer`, colour maps."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import ClassVar

import cv2
import numpy as np
import pyarrow.parquet as pq
import pytest
import torch
from torch import nn

from ucfnet.colorize import colorize_disparity, colorize_error, colorize_uncertainty, write_png
from ucfnet.data.formats import read_image, read_pfm, write_image
from ucfnet.data.pairs import StereoPair
from ucfnet.errors import InputFileError
from ucfnet.inference.predictor import infer_to_directory, predict_pair, predict_pairs
from ucfnet.inference.store import (
    PREDICTION_SCHEMA,
    PREDICTIONS_TABLE,
    Prediction,
    file_stem,
    read_prediction,
    read_prediction_table,
)
from ucfnet.io.checkpoints import Checkpoint, load_checkpoint, save_checkpoint
from ucfnet.io.checksums import file_checksum
from ucfnet.models.area.network import AreaUncertaintyNet
from ucfnet.models.stereo.network import UCFNet
from ucfnet.runtime.precision import set_precision

MAX_DISP = 32


class EncodedStereo(nn.Module):
    """Reads its answer off the left image: disparity = 64·red, σ = 2·green."""

    config: ClassVar[dict] = {}

    def forward(self, left: torch.Tensor, right: torch.Tensor) -> dict[str, torch.Tensor]:
        disparity = left[:, 0] * 64
        return {"disparity": disparity, "uncertainty": left[:, 1] * 2, "disparity_unrefined": disparity}


class EncodedArea(nn.Module):
    """Area probability = blue channel."""

    config: ClassVar[dict] = {}

    def probability(self, left: torch.Tensor, disparity: torch.Tensor, sigma: torch.Tensor) -> torch.Tensor:
        return left[:, 2]


def _image(seed: int, shape: tuple[int, int] = (20, 36)) -> np.ndarray:
    return np.random.default_rng(seed).random((*shape, 3), dtype=np.float32)


def _pair_files(tmp_path: Path, name: str, seed: int, shape: tuple[int, int] = (20, 36)) -> StereoPair:
    left, right = tmp_path / f"{name}_l.png", tmp_path / f"{name}_r.png"
    write_image(left, _image(seed, shape))
    write_image(right, _image(seed + 1, shape))
    return StereoPair(name, "test", "target", "train", left, right, None, None, *shape)


def test_predict_pair_returns_float32_maps_from_the_networks():
    left = _image(0)
    checkpoint = Checkpoint(stereo=EncodedStereo(), area=EncodedArea())
    prediction = predict_pair(checkpoint, left, _image(1), "cpu")
    assert prediction.disparity.dtype == np.float32 and prediction.disparity.shape == (20, 36)
    np.testing.assert_allclose(prediction.disparity, left[..., 0] * 64, rtol=1e-6)
    np.testing.assert_allclose(prediction.sigma, left[..., 1] * 2, rtol=1e-6)
    np.testing.assert_allclose(prediction.area, left[..., 2], rtol=1e-6)
    assert predict_pair(Checkpoint(stereo=EncodedStereo()), left, _image(1)).area is None
    without = predict_pair(checkpoint, left, _image(1), "cpu", with_area=False)
    assert without.area is None
    np.testing.assert_array_equal(without.disparity, prediction.disparity)


class ShapeRecordingStereo(EncodedStereo):
    """EncodedStereo that remembers the input size it was given."""

    seen: ClassVar[list[tuple[int, int]]] = []

    def forward(self, left: torch.Tensor, right: torch.Tensor) -> dict[str, torch.Tensor]:
        self.seen.append(tuple(left.shape[-2:]))
        return super().forward(left, right)


def test_at_a_scale_the_network_sees_resized_images_and_the_maps_come_back_at_input_resolution():
    left = np.empty((40, 72, 3), dtype=np.float32)
    left[...] = (0.25, 0.5, 0.75)  # disparity 16 px, sigma 1 px, area 0.75 wherever the network looks
    stereo = ShapeRecordingStereo()
    prediction = predict_pair(Checkpoint(stereo=stereo, area=EncodedArea()), left, left.copy(), "cpu", scale=0.5)
    assert stereo.seen[-1] == (20, 36)
    assert prediction.shape == prediction.sigma.shape == prediction.area.shape == (40, 72)
    np.testing.assert_allclose(prediction.disparity, 32.0, rtol=1e-5)  # 16 px seen at 0.5 = 32 input px
    np.testing.assert_allclose(prediction.sigma, 2.0, rtol=1e-5)
    np.testing.assert_allclose(prediction.area, 0.75, rtol=1e-5)  # no unit: only resized


def test_a_scaled_pair_is_stored_at_its_input_resolution(tmp_path: Path):
    pair = dataclasses.replace(_pair_files(tmp_path, "p0", 0, (24, 40)), scale=0.25)
    table = predict_pairs(Checkpoint(stereo=EncodedStereo()), [pair], tmp_path / "store", "cpu")
    assert (table["height"][0], table["width"][0]) == (24, 40)
    assert read_prediction(tmp_path / "store" / "p0.npz").disparity.shape == (24, 40)


def test_predict_pair_restores_training_mode():
    stereo = EncodedStereo().train()
    predict_pair(Checkpoint(stereo=stereo), _image(0), _image(1))
    assert stereo.training


def test_predict_pair_rejects_mismatched_sizes_and_unscaled_images():
    checkpoint = Checkpoint(stereo=EncodedStereo())
    with pytest.raises(InputFileError, match=r"a\.png.*20x36.*b\.png.*20x30"):
        predict_pair(checkpoint, _image(0), _image(1, (20, 30)), names=("a.png", "b.png"))
    with pytest.raises(InputFileError, match=r"\[0, 1\]"):
        predict_pair(checkpoint, _image(0) * 255, _image(1) * 255)


def test_predict_pair_with_the_real_tiny_networks():
    stereo = UCFNet(max_disp=MAX_DISP, width=0.125)
    area = AreaUncertaintyNet(width=0.125, disparity_scale=MAX_DISP)
    prediction = predict_pair(Checkpoint(stereo=stereo, area=area), _image(0, (30, 70)), _image(1, (30, 70)))
    assert prediction.disparity.shape == prediction.sigma.shape == prediction.area.shape == (30, 70)
    assert np.all(prediction.sigma >= 0) and np.all((prediction.area > 0) & (prediction.area < 1))


def test_predict_pairs_writes_the_store_and_reads_back(tmp_path):
    pairs = [_pair_files(tmp_path, "p0", 0), _pair_files(tmp_path, "p1", 10)]
    out = tmp_path / "predictions"
    frame = predict_pairs(Checkpoint(stereo=EncodedStereo(), area=EncodedArea()), pairs, out, "cpu")
    assert list(frame["pair_id"]) == ["p0", "p1"]
    assert pq.read_schema(out / PREDICTIONS_TABLE).equals(PREDICTION_SCHEMA)
    table = read_prediction_table(out)
    assert list(table["npz"]) == ["p0.npz", "p1.npz"]
    with np.load(out / "p0.npz") as archive:
        assert archive["disparity"].dtype == np.float32 and archive["sigma"].dtype == np.float16
        assert archive["area"].dtype == np.float16
    stored = read_prediction(out / "p0.npz")
    assert stored.sigma.dtype == np.float32
    np.testing.assert_allclose(table.loc[0, "sigma_mean"], stored.sigma.mean(), rtol=1e-3)
    assert table.loc[0, "height"] == 20 and table.loc[0, "width"] == 36


def test_predict_pairs_without_area_net_stores_no_area(tmp_path):
    pairs = [_pair_files(tmp_path, "p0", 0)]
    frame = predict_pairs(Checkpoint(stereo=EncodedStereo()), pairs, tmp_path / "out", "cpu")
    assert frame["area_mean"].isna().all()
    assert read_prediction(tmp_path / "out" / "p0.npz").area is None


def test_a_failed_run_keeps_the_previous_store(tmp_path):
    good = [_pair_files(tmp_path, "p0", 0)]
    out = tmp_path / "predictions"
    predict_pairs(Checkpoint(stereo=EncodedStereo()), good, out)
    broken = StereoPair("p9", "test", "target", "train", tmp_path / "missing_l.png",
                        tmp_path / "missing_r.png", None, None, 20, 36)
    with pytest.raises(InputFileError, match=r"missing_l\.png"):
        predict_pairs(Checkpoint(stereo=EncodedStereo()), [*good, broken], out)
    assert sorted(p.name for p in out.iterdir()) == ["p0.npz", PREDICTIONS_TABLE]
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".predictions")]


def test_unsafe_pair_id_is_refused():
    with pytest.raises(InputFileError, match="cannot name a file"):
        file_stem("../escape")


def test_read_prediction_reports_missing_arrays(tmp_path):
    np.savez_compressed(tmp_path / "bad.npz", disparity=np.zeros((2, 2), np.float32))
    with pytest.raises(InputFileError, match="sigma"):
        read_prediction(tmp_path / "bad.npz")


def test_infer_to_directory_writes_input_resolution_maps(tmp_path):
    stereo = UCFNet(max_disp=MAX_DISP, width=0.125)
    area = AreaUncertaintyNet(width=0.125, disparity_scale=MAX_DISP)
    checkpoint = save_checkpoint(tmp_path / "model.pt", stereo=stereo, area=area)
    pair = _pair_files(tmp_path, "x", 3, (27, 45))
    written = infer_to_directory(checkpoint, pair.left, pair.right, tmp_path / "out", "cpu")
    assert set(written) == {"disparity", "uncertainty_pixel", "uncertainty_area", "disparity_png", "record"}
    assert read_pfm(written["disparity"]).shape == (27, 45)
    assert read_pfm(written["uncertainty_area"]).shape == (27, 45)
    assert cv2.imread(str(written["disparity_png"])).shape == (27, 45, 3)

    # a checkpoint without an area net must not leave the earlier area map behind
    save_checkpoint(tmp_path / "stereo_only.pt", stereo=stereo)
    written = infer_to_directory(tmp_path / "stereo_only.pt", pair.left, pair.right, tmp_path / "out", "cpu")
    assert "uncertainty_area" not in written and not (tmp_path / "out" / "uncertainty_area.pfm").exists()


def test_infer_names_both_files_when_sizes_differ(tmp_path):
    save_checkpoint(tmp_path / "model.pt", stereo=UCFNet(max_disp=MAX_DISP, width=0.125))
    left, right = tmp_path / "left.png", tmp_path / "right.png"
    write_image(left, _image(0, (20, 36)))
    write_image(right, _image(1, (20, 40)))
    with pytest.raises(InputFileError, match=r"left\.png.*right\.png"):
        infer_to_directory(tmp_path / "model.pt", left, right, tmp_path / "out", "cpu")
    assert not (tmp_path / "out").exists()


def test_colour_maps_mark_invalid_pixels_black_and_write_png(tmp_path):
    disparity = np.array([[0.0, 10.0], [np.inf, 20.0]], dtype=np.float32)
    image = colorize_disparity(disparity)
    assert image.dtype == np.uint8 and image.shape == (2, 2, 3)
    assert not image[0, 0].any() and not image[1, 0].any() and image[1, 1].any()
    assert not np.array_equal(image[0, 1], image[1, 1])
    error = colorize_error(disparity, np.array([[5.0, 0.0], [1.0, 20.0]], dtype=np.float32))
    assert not error[0, 1].any() and error[0, 0].any()
    sigma = colorize_uncertainty(np.array([[0.1, np.nan], [1.0, 3.0]], dtype=np.float32))
    assert not sigma[0, 1].any() and sigma[0, 0].any()
    write_png(tmp_path / "c.png", image)
    np.testing.assert_array_equal(cv2.cvtColor(cv2.imread(str(tmp_path / "c.png")), cv2.COLOR_BGR2RGB), image)


def test_prediction_shape_property():
    assert Prediction(np.zeros((3, 4), np.float32), np.zeros((3, 4), np.float32)).shape == (3, 4)


class CountingStereo(EncodedStereo):
    calls = 0

    def forward(self, left: torch.Tensor, right: torch.Tensor) -> dict[str, torch.Tensor]:
        CountingStereo.calls += 1
        return super().forward(left, right)


def _saved(tmp_path: Path, name: str, offset: float = 0.0) -> Checkpoint:
    """A checkpoint file (for its checksum) whose network is the counting stand-in."""
    stereo = UCFNet(max_disp=MAX_DISP, width=0.125)
    with torch.no_grad():
        next(stereo.parameters()).add_(offset)
    path = save_checkpoint(tmp_path / name, stereo=stereo)
    return Checkpoint(stereo=CountingStereo(), path=path)


def test_only_new_pairs_are_predicted_when_the_model_is_unchanged(tmp_path):
    out = tmp_path / "predictions"
    old = [_pair_files(tmp_path, f"p{k}", 10 * k) for k in range(3)]
    model = _saved(tmp_path, "model.pt")
    CountingStereo.calls = 0
    first = predict_pairs(model, old, out, reuse_from=out)
    assert CountingStereo.calls == 3 and set(first["model_sha256"]) == {file_checksum(model.path)}
    before = {pair.pair_id: (out / f"{pair.pair_id}.npz").read_bytes() for pair in old}
    new = _pair_files(tmp_path, "p9", 90)
    CountingStereo.calls = 0
    second = predict_pairs(model, [*old, new], out, reuse_from=out)
    assert CountingStereo.calls == 1  # only the new pair
    assert list(second["pair_id"]) == ["p0", "p1", "p2", "p9"]
    assert second.iloc[:3].drop(columns="npz").equals(first.drop(columns="npz"))  # reused rows as they were
    assert all((out / f"{pair.pair_id}.npz").read_bytes() == before[pair.pair_id] for pair in old)
    # a pair at another scale (an edited ?scale=, or the one ?scale=auto chose for a grown target) is predicted again
    CountingStereo.calls = 0
    third = predict_pairs(model, [dataclasses.replace(old[0], scale=0.5), *old[1:], new], out, reuse_from=out)
    assert CountingStereo.calls == 1 and list(third["scale"]) == [0.5, 1.0, 1.0, 1.0]
    # a changed model file re-predicts every pair; so does another precision
    CountingStereo.calls = 0
    predict_pairs(_saved(tmp_path, "other.pt", offset=0.5), [*old, new], out, reuse_from=out)
    assert CountingStereo.calls == 4
    CountingStereo.calls = 0
    set_precision("bf16")
    try:
        predict_pairs(_saved(tmp_path, "other.pt", offset=0.5), [*old, new], out, reuse_from=out)
    finally:
        set_precision("fp32")
    assert CountingStereo.calls == 4
    assert set(read_prediction_table(out)["precision"]) == {"bf16"}


def test_a_store_from_before_the_model_key_is_predicted_again(tmp_path):
    out = tmp_path / "predictions"
    pairs = [_pair_files(tmp_path, "p0", 0)]
    model = _saved(tmp_path, "model.pt")
    predict_pairs(model, pairs, out)
    table = pq.read_table(out / PREDICTIONS_TABLE)
    pq.write_table(table.drop(["model_sha256"]), out / PREDICTIONS_TABLE)  # an older store's layout
    CountingStereo.calls = 0
    predict_pairs(model, pairs, out, reuse_from=out)
    assert CountingStereo.calls == 1 and read_prediction_table(out)["model_sha256"].notna().all()


def test_bf16_prediction_is_close_to_fp32():
    stereo = UCFNet(max_disp=MAX_DISP, width=0.125).eval()
    left, right = _image(0, (32, 64)), _image(1, (32, 64))
    reference = predict_pair(Checkpoint(stereo=stereo), left, right)
    set_precision("bf16")
    try:
        low = predict_pair(Checkpoint(stereo=stereo), left, right)
    finally:
        set_precision("fp32")
    assert low.disparity.dtype == np.float32 and np.isfinite(low.disparity).all()
    assert not np.array_equal(low.disparity, reference.disparity)  # it did run in bf16
    assert np.abs(low.disparity - reference.disparity).mean() < 0.05 * MAX_DISP  # untrained: accuracy is benchmarked
    with pytest.raises(ValueError, match="precision 'fp16'"):
        set_precision("fp16")


def test_two_infer_runs_into_one_folder_leave_one_runs_whole_set(tmp_path):
    import json
    import threading

    checkpoints = [save_checkpoint(tmp_path / f"m{k}.pt", stereo=UCFNet(max_disp=MAX_DISP, width=0.125))
                   for k in range(2)]
    pairs = [_pair_files(tmp_path, f"x{k}", 3 + 10 * k, (24, 40)) for k in range(2)]
    out = tmp_path / "out"
    threads = [threading.Thread(target=infer_to_directory, args=(c, p.left, p.right, out, "cpu"))
               for c, p in zip(checkpoints, pairs)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    record = json.loads((out / "infer.json").read_text())
    winner = next(k for k in range(2) if record["left"] == str(pairs[k].left))
    assert record["model_sha256"] == file_checksum(checkpoints[winner])
    expected = predict_pair(load_checkpoint(checkpoints[winner]), read_image(pairs[winner].left),
                            read_image(pairs[winner].right))
    # two forwards at once split their threads differently: equal to float rounding, not bit for bit
    # (2.4e-3 seen in a CI run on a loaded machine; the two networks differ by far more, checked below)
    np.testing.assert_allclose(read_pfm(out / "disparity.pfm"), expected.disparity, atol=1e-2)
    np.testing.assert_allclose(read_pfm(out / "uncertainty_pixel.pfm"), expected.sigma, atol=1e-2)
    loser = predict_pair(load_checkpoint(checkpoints[1 - winner]), read_image(pairs[1 - winner].left),
                         read_image(pairs[1 - winner].right))
    assert np.abs(read_pfm(out / "disparity.pfm") - loser.disparity).max() > 0.1  # not the other run's map


@pytest.fixture
def small_disk(tmp_path):
    """A real 512 KiB tmpfs (root only; skipped where the machine allows no mount)."""
    import os
    import subprocess

    mount = tmp_path / "disk"
    mount.mkdir()
    if os.geteuid() != 0 or subprocess.run(["mount", "-t", "tmpfs", "-o", "size=512k", "tmpfs", str(mount)],
                                           capture_output=True).returncode != 0:
        pytest.skip("cannot mount a tmpfs here")
    yield mount
    subprocess.run(["umount", str(mount)], check=True)


def _fill_leaving(folder: Path, free_bytes: int) -> None:
    import os

    filler = folder / "filler"
    fd = os.open(filler, os.O_WRONLY | os.O_CREAT)
    try:
        while os.write(fd, b"\0" * 4096):
            pass
    except OSError:
        os.ftruncate(fd, max(os.fstat(fd).st_size - free_bytes, 0))
    finally:
        os.close(fd)


def test_a_full_disk_during_infer_keeps_the_previous_set(tmp_path, small_disk):
    import json

    stereo = UCFNet(max_disp=MAX_DISP, width=0.125)
    area = AreaUncertaintyNet(width=0.125, disparity_scale=MAX_DISP)
    checkpoint = save_checkpoint(tmp_path / "model.pt", stereo=stereo, area=area)
    first, second = _pair_files(tmp_path, "a", 1, (64, 96)), _pair_files(tmp_path, "b", 2, (64, 96))
    out = small_disk / "out"
    infer_to_directory(checkpoint, first.left, first.right, out, "cpu")
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    assert sorted(before) == ["disparity.pfm", "disparity.png", "infer.json", "uncertainty_area.pfm",
                              "uncertainty_pixel.pfm"]  # the whole set, and no lock file left behind
    _fill_leaving(small_disk, 40_000)  # room for one 24 KB map, not for the set
    with pytest.raises(InputFileError, match=r"--out .*out: cannot write the maps there \(No space left on device\)"):
        infer_to_directory(checkpoint, second.left, second.right, out, "cpu")
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before  # the old set, whole, nothing staged
    assert json.loads(before["infer.json"])["left"] == str(first.left)
    (small_disk / "filler").unlink()
    infer_to_directory(checkpoint, second.left, second.right, out, "cpu")
    assert json.loads((out / "infer.json").read_text())["left"] == str(second.left)
    assert sorted(p.name for p in out.iterdir()) == sorted(before)
