"""Synthetic domains, the Motorcycle pair and the prepare step."""

from __future__ import annotations

import cv2
import numpy as np
from pathlib import Path

import pytest
import yaml

import ucfnet.data.synthetic as synthetic
from ucfnet.data.formats import read_calib, read_disparity, read_image, read_occlusion_mask
from ucfnet.data.manifest import read_manifest
from ucfnet.data.motorcycle import prepare_motorcycle
from ucfnet.data.prepare import manifest_specs, prepare_builtin_datasets, write_manifests
from ucfnet.config import Params, parse_params
from ucfnet.data.specs import resolve_dataset
from ucfnet.data.synthetic import SyntheticSpec, generate_synthetic_domain, render_scene, scene_rng
from ucfnet.errors import DatasetError, InputFileError

H, W = 64, 128


def _warp_right_to_left(right: np.ndarray, disparity: np.ndarray) -> np.ndarray:
    height, width = disparity.shape
    map_x = (np.arange(width, dtype=np.float32)[None, :] - disparity).astype(np.float32)
    map_y = np.repeat(np.arange(height, dtype=np.float32)[:, None], width, axis=1)
    return cv2.remap(right, map_x, map_y, cv2.INTER_LINEAR)


def test_right_view_warps_onto_left_on_non_occluded_pixels(tmp_path):
    scenes = generate_synthetic_domain(tmp_path / "src", "source", 3, H, W, max_disparity=24, seed=3)
    for scene in scenes:
        left, right = read_image(scene / "im0.png"), read_image(scene / "im1.png")
        disparity = read_disparity(scene / "disp0GT.pfm")
        nonoccluded = read_occlusion_mask(scene / "mask0nocc.png")
        assert 0.5 < nonoccluded.mean() < 1.0  # occlusions exist and are a minority
        error = np.abs(_warp_right_to_left(right, disparity) - left).mean(axis=2)
        assert np.median(error[nonoccluded]) < 0.02
        # Occluded pixels do not match: the mask is informative, not just conservative.
        assert np.median(error[~nonoccluded]) > 2 * np.median(error[nonoccluded])


def test_right_disparity_is_consistent_with_left():
    scene = render_scene(scene_rng(0, "source", 0), "source", H, W, 1.0, 20.0)
    rows, cols = np.nonzero(scene.nonoccluded)
    match = np.round(cols - scene.disparity[rows, cols]).astype(int)
    np.testing.assert_allclose(scene.right_disparity[rows, match], scene.disparity[rows, cols], atol=0.3)


@pytest.mark.parametrize("kind, lo, hi", [("source", 1.0, 30.0), ("target", 4.0, 20.0), ("holdout", 3.0, 25.0)])
def test_disparity_range_and_determinism(kind, lo, hi):
    first = render_scene(scene_rng(7, kind, 2), kind, H, W, lo, hi)
    again = render_scene(scene_rng(7, kind, 2), kind, H, W, lo, hi)
    other = render_scene(scene_rng(8, kind, 2), kind, H, W, lo, hi)
    assert first.left.shape == (H, W, 3) and first.left.dtype == np.float32
    assert lo - 1e-3 <= first.disparity.min() and first.disparity.max() <= hi + 1e-3
    assert np.unique(np.round(first.disparity)).size > 3  # several depths, not one plane
    np.testing.assert_array_equal(first.left, again.left)
    np.testing.assert_array_equal(first.disparity, again.disparity)
    assert not np.array_equal(first.left, other.left)


def test_generated_files_are_byte_identical_for_a_seed(tmp_path):
    a = generate_synthetic_domain(tmp_path / "a", "target", 2, H, W, 20, seed=5, min_disparity=4)
    b = generate_synthetic_domain(tmp_path / "b", "target", 2, H, W, 20, seed=5, min_disparity=4)
    for scene_a, scene_b in zip(a, b):
        for name in ("im0.png", "im1.png", "disp0GT.pfm", "mask0nocc.png", "calib.txt"):
            assert (scene_a / name).read_bytes() == (scene_b / name).read_bytes()


def test_target_domain_differs_from_source():
    source = [render_scene(scene_rng(0, "source", i), "source", H, W, 1, 30) for i in range(8)]
    target = [render_scene(scene_rng(0, "target", i), "target", H, W, 1, 30) for i in range(8)]

    def warp_error(scene):  # sensor noise, blur and exposure jitter break exact photo-consistency
        error = np.abs(_warp_right_to_left(scene.right, scene.disparity) - scene.left).mean(axis=2)
        return np.median(error[scene.nonoccluded])

    def saturation(scene):
        return float(np.mean(scene.left.max(axis=2) - scene.left.min(axis=2)))

    # Source photos are colour; target photos are tinted grayscale, so colour saturation drops.
    assert np.mean([saturation(s) for s in target]) < np.mean([saturation(s) for s in source])
    # Target disparity grows towards the bottom of the image (the ground plane).
    bottom_minus_top = [s.disparity[-H // 8:].mean() - s.disparity[:H // 8].mean() for s in target]
    assert np.mean(bottom_minus_top) > 0
    # The target's photometric changes make left and right differ in brightness.
    assert np.mean([abs(s.left.mean() - s.right.mean()) for s in target]) > np.mean(
        [abs(s.left.mean() - s.right.mean()) for s in source])
    assert np.mean([warp_error(s) for s in target]) > 3 * np.mean([warp_error(s) for s in source])


def test_grayscale_target_writes_single_channel_images(tmp_path):
    scene = generate_synthetic_domain(tmp_path / "t", "target", 1, H, W, 20, seed=1, grayscale=True,
                                      min_disparity=4)[0]
    assert cv2.imread(str(scene / "im0.png"), cv2.IMREAD_UNCHANGED).ndim == 2
    image = read_image(scene / "im0.png")
    np.testing.assert_array_equal(image[..., 0], image[..., 2])


def test_calibration_gives_depth_from_disparity(tmp_path):
    scene = generate_synthetic_domain(tmp_path / "s", "source", 1, H, W, 20, seed=0, focal=100.0,
                                      baseline_mm=250.0)[0]
    calib = read_calib(scene / "calib.txt")
    disparity = read_disparity(scene / "disp0GT.pfm")
    assert (calib.focal, calib.baseline, calib.doffs, calib.ndisp) == (100.0, 250.0, 0.0, 20)
    assert (calib.width, calib.height) == (W, H)
    assert calib.vmin == pytest.approx(disparity.min(), rel=1e-4)
    np.testing.assert_allclose(calib.depth(disparity), 100.0 * 250.0 / disparity, rtol=1e-5)


def test_bad_arguments_are_errors(tmp_path):
    with pytest.raises(DatasetError, match="kind"):
        generate_synthetic_domain(tmp_path / "x", "other", 1, H, W, 20, seed=0)
    with pytest.raises(DatasetError, match="0 < min < max"):
        generate_synthetic_domain(tmp_path / "x", "source", 1, H, W, 20, seed=0, min_disparity=30)
    with pytest.raises(DatasetError, match="n_pairs"):
        generate_synthetic_domain(tmp_path / "x", "source", 0, H, W, 20, seed=0)
    assert not (tmp_path / "x").exists()


def test_interrupted_generation_leaves_nothing_half_written(tmp_path, monkeypatch):
    out = tmp_path / "domain"
    generate_synthetic_domain(out, "source", 2, H, W, 20, seed=0)
    before = sorted(p.name for p in out.iterdir())
    calls = {"n": 0}
    real = synthetic.render_scene

    def failing(*args, **kwargs):
        calls["n"] += 1
        if calls["n"] == 3:
            raise KeyboardInterrupt
        return real(*args, **kwargs)

    monkeypatch.setattr(synthetic, "render_scene", failing)
    with pytest.raises(KeyboardInterrupt):
        generate_synthetic_domain(out, "source", 5, H, W, 20, seed=1)
    assert sorted(p.name for p in out.iterdir()) == before  # the old domain is intact
    assert [p.name for p in tmp_path.iterdir()] == ["domain"]  # no temporary folder left


def test_motorcycle_pair(tmp_path):
    scene = prepare_motorcycle(tmp_path / "mb")
    left, right = read_image(scene / "im0.png"), read_image(scene / "im1.png")
    disparity = read_disparity(scene / "disp0GT.pfm")
    assert left.shape == right.shape == (500, 741, 3) and disparity.shape == (500, 741)
    assert 0.02 < (disparity == 0).mean() < 0.2  # inf (invalid) became 0
    calib = read_calib(scene / "calib.txt")
    scale = 741 / 2964
    assert calib.focal == pytest.approx(3979.911 * scale, rel=1e-5)
    assert calib.doffs == pytest.approx(124.343 * scale, rel=1e-5)
    assert calib.baseline == pytest.approx(193.001)
    assert calib.ndisp == 68 and calib.vmax >= disparity.max() - 1e-3
    pairs = resolve_dataset(f"middlebury:{tmp_path / 'mb'}", tmp_path)
    assert len(pairs) == 1 and pairs[0].has_gt and (pairs[0].height, pairs[0].width) == (500, 741)


def _tiny_params(**mono: object) -> Params:
    data = yaml.safe_load((Path(__file__).resolve().parents[1] / "fixtures" / "params_tiny.yaml").read_text())
    data["prepare"]["source"] = {"n_pairs": 3, "height": 32, "width": 64, "min_disparity": 1.0,
                                 "max_disparity": 12.0, "seed": 0}
    data["prepare"]["target"] = {"n_pairs": 2, "height": 32, "width": 64, "min_disparity": 2.0,
                                 "max_disparity": 8.0, "seed": 1, "grayscale": True}
    data["mono"].update(mono)
    return parse_params(data)


def test_prepare_builtin_datasets_writes_data_and_manifests(tmp_path):
    params = _tiny_params(test_pairs=1)
    (tmp_path / "manifests" / "targets").mkdir(parents=True)
    (tmp_path / "manifests" / "targets" / "kitti2015-x.parquet").write_bytes(b"another dataset's manifest")
    prepare_builtin_datasets(params.prepare, tmp_path)
    source = write_manifests(params, tmp_path, "source")
    manifests = {**source, **write_manifests(params, tmp_path, "targets")}
    assert (tmp_path / "manifests" / "targets" / "kitti2015-x.parquet").exists()  # left alone
    assert list(source) == ["synthetic-source"] and source["synthetic-source"].parent.name == "source"
    counts = {name: len(read_manifest(path)) for name, path in manifests.items()}
    assert counts == {"synthetic-source": 3, "synthetic-target": 2, "middlebury-motorcycle": 1,
                      "synthetic-holdout": 2, "pairs:data/ingested": 0}  # a fresh clone's: no pairs yet
    holdout_pairs = resolve_dataset("synthetic-holdout", tmp_path)
    assert all(p.has_gt for p in holdout_pairs) and (tmp_path / "synthetic" / "holdout").is_dir()
    source_pairs = resolve_dataset("synthetic-source", tmp_path)
    assert source_pairs == read_manifest(manifests["synthetic-source"])
    assert {p.domain for p in source_pairs} == {"source"}
    target_pairs = resolve_dataset("synthetic-target", tmp_path)
    assert {p.domain for p in target_pairs} == {"target"} and all(p.has_gt for p in target_pairs)
    assert max(read_disparity(p.disparity).max() for p in target_pairs) <= 8 + 1e-3
    # the mono dataset's last pair is held out; the other datasets keep their split
    assert [p.split for p in read_manifest(manifests["synthetic-target"])] == ["train", "test"]
    assert {p.split for p in read_manifest(manifests["synthetic-source"])} == {"train"}


def test_held_out_split_follows_the_mono_dataset_param(tmp_path):
    params = _tiny_params(dataset="synthetic-source", test_pairs=2)
    prepare_builtin_datasets(params.prepare, tmp_path)
    manifests = write_manifests(params, tmp_path, "targets")
    assert [p.split for p in read_manifest(manifests["synthetic-source"])] == ["train", "test", "test"]
    # pre-training reads its own group's manifest: every source pair, none held out for mono
    pretraining = write_manifests(params, tmp_path, "source")
    assert {p.split for p in read_manifest(pretraining["synthetic-source"])} == {"train"}
    assert {p.split for p in read_manifest(manifests["synthetic-target"])} == {"train"}


def test_builtin_missing_ground_truth_is_an_error(tmp_path):
    spec = SyntheticSpec(n_pairs=1, height=32, width=64, min_disparity=1, max_disparity=12, seed=0)
    synthetic.generate_from_spec(tmp_path / "synthetic" / "source", "source", spec)
    gt = tmp_path / "synthetic" / "source" / "source_00000" / "disp0GT.pfm"
    gt.unlink()
    with pytest.raises(InputFileError, match="ground truth") as info:
        resolve_dataset("synthetic-source", tmp_path)
    assert str(gt) in str(info.value)


def test_holdout_domain_is_compressed_and_vignetted():
    scenes = [render_scene(scene_rng(0, "holdout", i), "holdout", H, W, 3, 25) for i in range(3)]
    for scene in scenes:
        # JPEG: every value is a multiple of 1/255 (the decoded 8-bit image)
        np.testing.assert_allclose(scene.left * 255, np.round(scene.left * 255), atol=1e-3)
        assert scene.left.shape == (H, W, 3)
    corners = np.mean([s.left[[0, 0, -1, -1], [0, -1, 0, -1]].mean() for s in scenes])
    centre = np.mean([s.left[H // 2 - 4:H // 2 + 4, W // 2 - 8:W // 2 + 8].mean() for s in scenes])
    assert corners < centre


def test_ground_plane_probability_gives_scenes_with_and_without_ground():
    # A ground plane makes the bottom row the nearest (largest-disparity) band of the background.
    bottoms = [render_scene(scene_rng(1, "source", i), "source", H, W, 1, 30).disparity[-1].min()
               for i in range(12)]
    assert min(bottoms) < 12 < max(bottoms)


def test_another_stream_never_repeats_the_written_pairs():
    written = render_scene(scene_rng(4, "source", 0), "source", H, W, 1, 30)
    streamed = render_scene(scene_rng(4, "source", 0, stream=1), "source", H, W, 1, 30)
    assert not np.array_equal(written.left, streamed.left)


def test_a_dataset_named_at_two_scales_has_one_manifest() -> None:
    params = _tiny_params()
    params = params.model_copy(update={"evaluate": params.evaluate.model_copy(
        update={"targets": ["middlebury-motorcycle", "synthetic-target?scale=0.5"]})})
    assert manifest_specs(params, "targets") == ["synthetic-target", "middlebury-motorcycle", "pairs:data/ingested"]
