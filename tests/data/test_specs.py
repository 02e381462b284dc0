"""Dataset specs on tiny fixture trees of every layout, and every kind of bad input."""

from __future__ import annotations

import re
from pathlib import Path

import cv2
import numpy as np
import pytest

from ucfnet.data.formats import Calibration, write_calib, write_kitti_disparity, write_pfm
from ucfnet.data.manifest import read_rejected
from ucfnet.data.pairs import pair_id_for
from ucfnet.data.specs import KNOWN_KINDS, parse_spec, rejected_path, resolve_dataset, scan_dataset
from ucfnet.errors import DatasetError, InputFileError

H, W = 6, 8


def _image(path: Path, seed: int, gray: bool = False, size: tuple[int, int] = (H, W)) -> Path:
    rng = np.random.default_rng(seed)
    shape = size if gray else (*size, 3)
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), rng.integers(0, 256, size=shape, dtype=np.uint8))
    return path


def _pfm(path: Path, value: float = 3.0, size: tuple[int, int] = (H, W)) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    disparity = np.full(size, value, np.float32)
    disparity[0, 0] = np.inf
    write_pfm(path, disparity)
    return path


def _kitti(path: Path, value: float = 5.0) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    write_kitti_disparity(path, np.full((H, W), value, np.float32))
    return path


def _scene(root: Path, name: str, seed: int, gt: bool = True, calib: bool = True, gray: bool = False) -> Path:
    scene = root / name
    _image(scene / "im0.png", seed, gray)
    _image(scene / "im1.png", seed + 1000, gray)
    if gt:
        _pfm(scene / "disp0GT.pfm")
    if calib:
        write_calib(scene / "calib.txt", Calibration(focal=10.0, baseline=50.0, width=W, height=H, ndisp=16))
    return scene


def _sceneflow(root: Path, seed0: int = 0) -> Path:
    for s, split in enumerate(("TRAIN", "TEST")):
        for f, frame in enumerate(("0006", "0007")):
            seed = seed0 + 10 * s + 2 * f
            _image(root / "frames_finalpass" / split / "A" / "0000" / "left" / f"{frame}.png", seed)
            _image(root / "frames_finalpass" / split / "A" / "0000" / "right" / f"{frame}.png", seed + 1)
            _pfm(root / "disparity" / split / "A" / "0000" / "left" / f"{frame}.pfm")
    return root


def _kitti_tree(root: Path, left: str, right: str, disp: str, n: int = 2) -> Path:
    for i in range(n):
        _image(root / "training" / left / f"{i:06d}_10.png", i)
        _image(root / "training" / left / f"{i:06d}_11.png", i + 50)  # second frame: no GT, skipped
        _image(root / "training" / right / f"{i:06d}_10.png", i + 100)
        _kitti(root / "training" / disp / f"{i:06d}_10.png")
    return root


def test_sceneflow_layout(tmp_path):
    pairs = resolve_dataset(f"sceneflow:{_sceneflow(tmp_path / 'FlyingThings3D')}", tmp_path)
    assert len(pairs) == 4
    assert sorted(p.split for p in pairs) == ["test", "test", "train", "train"]
    assert {p.domain for p in pairs} == {"source"} and {p.dataset for p in pairs} == {"sceneflow"}
    pair = pairs[0]
    assert pair.right.parent.name == "right" and pair.disparity.suffix == ".pfm"
    assert (pair.height, pair.width) == (H, W) and pair.has_gt


def test_sceneflow_parent_folder_of_several_datasets(tmp_path):
    _sceneflow(tmp_path / "sf" / "FlyingThings3D")
    _sceneflow(tmp_path / "sf" / "Monkaa", seed0=500)
    assert len(resolve_dataset(f"sceneflow:{tmp_path / 'sf'}", tmp_path)) == 8


def test_kitti2015_layout(tmp_path):
    root = _kitti_tree(tmp_path / "kitti15", "image_2", "image_3", "disp_occ_0")
    pairs = resolve_dataset(f"kitti2015:{root}", tmp_path)
    assert [p.left.name for p in pairs] == ["000000_10.png", "000001_10.png"]
    assert all(p.disparity.parent.name == "disp_occ_0" and p.domain == "target" for p in pairs)


def test_kitti2012_layout_accepts_training_dir_itself(tmp_path):
    root = _kitti_tree(tmp_path / "kitti12", "colored_0", "colored_1", "disp_occ", n=3)
    pairs = resolve_dataset(f"kitti2012:{root / 'training'}", tmp_path)
    assert len(pairs) == 3 and pairs[0].right.parent.name == "colored_1"


@pytest.mark.parametrize("kind", ["middlebury", "eth3d"])
def test_scene_layouts_with_optional_gt_and_calib(tmp_path, kind):
    _scene(tmp_path / kind, "a", 1, gray=kind == "eth3d")
    _scene(tmp_path / kind, "b", 2, gt=False, calib=False, gray=kind == "eth3d")
    pairs = resolve_dataset(f"{kind}:{tmp_path / kind}", tmp_path)
    by_scene = {p.left.parent.name: p for p in pairs}
    assert by_scene["a"].has_gt and by_scene["a"].calib.name == "calib.txt"
    assert not by_scene["b"].has_gt and by_scene["b"].calib is None
    assert {p.dataset for p in pairs} == {kind}


def test_unlabelled_pairs_skip_and_record_bad_files(tmp_path):
    root = tmp_path / "drive"
    for i in range(3):
        _image(root / "left" / f"{i}.png", i)
        _image(root / "right" / f"{i}.png", i + 10)
    _image(root / "left" / "only_left.png", 20)
    _image(root / "left" / "small.png", 21)
    _image(root / "right" / "small.png", 22, size=(H - 1, W))
    (root / "left" / "broken.png").write_bytes(b"not a png")
    _image(root / "right" / "broken.png", 23)
    (root / "left" / "notes.txt").write_text("ignored: not an image")
    result = scan_dataset(f"pairs:{root}", tmp_path)
    assert len(result.pairs) == 3
    assert {p.split for p in result.pairs} == {"unlabelled"} and not any(p.has_gt for p in result.pairs)
    reasons = {r.path.name: r.reason for r in result.rejected}
    assert set(reasons) == {"only_left.png", "small.png", "broken.png"}
    assert "no right image" in reasons["only_left.png"]
    assert "differs" in reasons["small.png"]
    assert "corrupt" in reasons["broken.png"]
    table = rejected_path("pairs-drive", tmp_path, "targets")
    assert len(resolve_dataset(f"pairs:{root}", tmp_path, rejected_table=table)) == 3
    assert {r.path.name for r in read_rejected(table)} == set(reasons)


def test_pair_id_is_a_content_hash(tmp_path):
    scene = _scene(tmp_path / "mb", "a", 1)
    pair = resolve_dataset(f"middlebury:{tmp_path / 'mb'}", tmp_path)[0]
    assert pair.pair_id == pair_id_for(scene / "im0.png", scene / "im1.png") and len(pair.pair_id) == 16
    moved = tmp_path / "elsewhere"
    (tmp_path / "mb").rename(moved)
    assert resolve_dataset(f"middlebury:{moved}", tmp_path)[0].pair_id == pair.pair_id
    assert pair_id_for(scene.parent.parent / "elsewhere" / "a" / "im1.png",
                       moved / "a" / "im0.png") != pair.pair_id


def test_unknown_kind_lists_known_kinds(tmp_path):
    with pytest.raises(DatasetError) as info:
        resolve_dataset("kitti2020:/x", tmp_path)
    for kind in KNOWN_KINDS:
        assert kind in str(info.value)
    with pytest.raises(DatasetError):
        parse_spec("middlebury:")


def test_builtin_not_prepared_says_to_run_prepare(tmp_path):
    for name in ("synthetic-source", "synthetic-target", "middlebury-motorcycle"):
        with pytest.raises(DatasetError, match="prepare"):
            resolve_dataset(name, tmp_path)


def test_missing_empty_and_wrong_layout_folders(tmp_path):
    with pytest.raises(DatasetError, match="not found"):
        resolve_dataset(f"kitti2015:{tmp_path / 'nope'}", tmp_path)
    (tmp_path / "empty").mkdir()
    with pytest.raises(DatasetError, match="empty"):
        resolve_dataset(f"middlebury:{tmp_path / 'empty'}", tmp_path)
    _scene(tmp_path / "mb", "a", 1)
    with pytest.raises(DatasetError, match="image_2"):
        resolve_dataset(f"kitti2015:{tmp_path / 'mb'}", tmp_path)
    with pytest.raises(DatasetError, match="frames_finalpass"):
        resolve_dataset(f"sceneflow:{tmp_path / 'mb'}", tmp_path)
    with pytest.raises(DatasetError, match="left/ and right/"):
        resolve_dataset(f"pairs:{tmp_path / 'mb'}", tmp_path)
    (tmp_path / "stray" / "sub").mkdir(parents=True)
    with pytest.raises(DatasetError, match=r"im0\.png"):
        resolve_dataset(f"eth3d:{tmp_path / 'stray'}", tmp_path)
    (tmp_path / "nomatch" / "left").mkdir(parents=True)
    (tmp_path / "nomatch" / "right").mkdir()
    with pytest.raises(DatasetError, match="no usable pairs"):
        resolve_dataset(f"pairs:{tmp_path / 'nomatch'}", tmp_path)


def test_labelled_size_mismatch_is_an_error_naming_the_file(tmp_path):
    scene = _scene(tmp_path / "mb", "a", 1)
    _image(scene / "im1.png", 5, size=(H, W + 2))
    with pytest.raises(InputFileError, match="differs") as info:
        resolve_dataset(f"middlebury:{tmp_path / 'mb'}", tmp_path)
    assert str(scene / "im1.png") in str(info.value)


def test_labelled_corrupt_image_is_an_error(tmp_path):
    root = _kitti_tree(tmp_path / "k", "image_2", "image_3", "disp_occ_0")
    bad = root / "training" / "image_3" / "000001_10.png"
    bad.write_bytes(b"\x89PNG broken")
    with pytest.raises(InputFileError, match="corrupt") as info:
        resolve_dataset(f"kitti2015:{root}", tmp_path)
    assert str(bad) in str(info.value)


def test_missing_promised_ground_truth(tmp_path):
    root = _kitti_tree(tmp_path / "k", "image_2", "image_3", "disp_occ_0")
    missing = root / "training" / "disp_occ_0" / "000000_10.png"
    missing.unlink()
    with pytest.raises(InputFileError, match="ground-truth") as info:
        resolve_dataset(f"kitti2015:{root}", tmp_path)
    assert str(missing) in str(info.value)
    sf = _sceneflow(tmp_path / "sf")
    gt = sf / "disparity" / "TEST" / "A" / "0000" / "left" / "0007.pfm"
    gt.unlink()
    with pytest.raises(InputFileError, match=re.escape(str(gt))):
        resolve_dataset(f"sceneflow:{sf}", tmp_path)


def test_nan_and_wrong_size_ground_truth_are_errors(tmp_path):
    scene = _scene(tmp_path / "mb", "a", 1)
    disparity = np.ones((H, W), np.float32)
    disparity[2, 2] = np.nan
    write_pfm(scene / "disp0GT.pfm", disparity)
    with pytest.raises(InputFileError, match="NaN") as info:
        resolve_dataset(f"middlebury:{tmp_path / 'mb'}", tmp_path)
    assert str(scene / "disp0GT.pfm") in str(info.value)
    _pfm(scene / "disp0GT.pfm", size=(H + 1, W))
    with pytest.raises(InputFileError, match="expected equal sizes"):
        resolve_dataset(f"middlebury:{tmp_path / 'mb'}", tmp_path)
    # Without validation the scan does not read ground truth at all.
    assert len(scan_dataset(f"middlebury:{tmp_path / 'mb'}", tmp_path, validate_gt=False).pairs) == 1


def test_duplicate_pairs_in_a_labelled_dataset(tmp_path):
    _scene(tmp_path / "mb", "a", 1)
    _scene(tmp_path / "mb", "b", 1)
    with pytest.raises(DatasetError, match="identical"):
        resolve_dataset(f"middlebury:{tmp_path / 'mb'}", tmp_path)


def test_two_specs_of_one_manifest_name_are_an_error_naming_both(tmp_path):
    import yaml

    from ucfnet.config import parse_params
    from ucfnet.data.prepare import manifest_specs

    data = yaml.safe_load((Path(__file__).resolve().parents[1] / "fixtures" / "params_tiny.yaml").read_text())
    data["targets"] = ["pairs:a/drive", "pairs:b/drive"]
    params = parse_params(data)
    with pytest.raises(DatasetError, match=r"'pairs:a/drive' and 'pairs:b/drive' would share the manifest name"):
        manifest_specs(params, "targets")
    assert manifest_specs(params, "source") == [params.pretrain.dataset]


# ---------------------------------------------------------------------------------- options


def test_spec_options_give_the_scale_and_the_unrectified_choice() -> None:
    from ucfnet.spec_options import SpecOptions, split_options
    from ucfnet.data.specs import spec_name

    assert split_options("pairs:cam") == ("pairs:cam", SpecOptions())
    assert split_options("pairs:cam?scale=0.5") == ("pairs:cam", SpecOptions(scale=0.5))
    assert split_options("middlebury-motorcycle?scale=0.25&unrectified=keep") == (
        "middlebury-motorcycle", SpecOptions(scale=0.25, keep_unrectified=True))
    assert parse_spec("middlebury:data/mb?scale=0.5") == ("middlebury", Path("data/mb"))
    # the options say how the pairs are seen, not which: the manifest's name ignores them
    assert spec_name("pairs:data/cam?scale=0.5") == spec_name("pairs:data/cam") == "pairs-cam"


@pytest.mark.parametrize("spec", ["pairs:cam?scale=0", "pairs:cam?scale=1.5", "pairs:cam?scale=half",
                                  "pairs:cam?zoom=2", "pairs:cam?scale=0.5&scale=0.25",
                                  "pairs:cam?unrectified=maybe", "pairs:cam?scale"])
def test_a_bad_spec_option_is_one_clear_error_naming_it(spec: str) -> None:
    from ucfnet.spec_options import split_options

    with pytest.raises(DatasetError, match=re.escape(repr(spec))):
        split_options(spec)


def test_scanned_pairs_carry_the_spec_scale(tmp_path: Path) -> None:
    scene = tmp_path / "mb" / "scene"
    scene.mkdir(parents=True)
    image = np.random.default_rng(0).integers(0, 255, (12, 20, 3), dtype=np.uint8)
    cv2.imwrite(str(scene / "im0.png"), image)
    cv2.imwrite(str(scene / "im1.png"), image[:, ::-1])
    assert [p.scale for p in scan_dataset(f"middlebury:{tmp_path / 'mb'}", tmp_path).pairs] == [1.0]
    pairs = scan_dataset(f"middlebury:{tmp_path / 'mb'}?scale=0.5", tmp_path).pairs
    assert [p.scale for p in pairs] == [0.5] and (pairs[0].height, pairs[0].width) == (12, 20)
