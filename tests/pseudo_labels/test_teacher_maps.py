"""A teacher's precomputed maps as a round's label source: the folder, its checks, its filters, the store."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml

from tests.pseudo_labels.test_label_store import EncodedStereo, _encoded_image
from ucfnet.config import TeacherParams, load_params
from ucfnet.data.formats import read_kitti_disparity, write_image, write_kitti_disparity, write_pfm
from ucfnet.data.pairs import StereoPair
from ucfnet.errors import ConfigError, InputFileError
from ucfnet.inference.predictor import predict_pairs
from ucfnet.inference.store import Prediction
from ucfnet.io.checkpoints import Checkpoint
from ucfnet.pseudo_labels.filters import filter_mask, label_from_prediction
from ucfnet.pseudo_labels.store import read_label_table, write_round_labels
from ucfnet.pseudo_labels.teacher_maps import TeacherFolder, TeacherView

H, W = 4, 6
FIXTURE_PARAMS = Path(__file__).resolve().parents[1] / "fixtures" / "params_tiny.yaml"


def _pair(tmp_path: Path, name: str, left_name: str | None = None) -> StereoPair:
    folder = tmp_path / "images" / name
    folder.mkdir(parents=True, exist_ok=True)
    left = folder / (left_name or f"{name}_left.png")
    return StereoPair(name, "test", "target", "train", left, folder / "right.png", None, None, H, W)


def _teacher(tmp_path: Path, maps: dict[str, np.ndarray], right: dict[str, np.ndarray] | None = None) -> Path:
    root = tmp_path / "teacher"
    (root / "right").mkdir(parents=True, exist_ok=True)
    for stem, disparity in maps.items():
        write_pfm(root / f"{stem}.pfm", disparity)
    for stem, disparity in (right or {}).items():
        np.save(root / "right" / f"{stem}.npy", disparity.astype(np.float32))
    return root


def test_maps_are_found_by_pair_id_or_left_stem_in_any_format(tmp_path):
    by_id, by_stem = _pair(tmp_path, "a1"), _pair(tmp_path, "b2", "scene_b.png")
    root = tmp_path / "teacher"
    root.mkdir()
    write_kitti_disparity(root / "a1.png", np.full((H, W), 5.0, np.float32))
    np.save(root / "scene_b.npy", np.full((H, W), 7.0, np.float32))
    (root / "notes.txt").write_text("not a map")
    folder = TeacherFolder.open(root)
    keys = folder.keys([by_id, by_stem])
    assert keys == {"a1": "a1", "b2": "scene_b"}
    tests = TeacherParams(maps=str(root))
    assert folder.view(by_id, keys["a1"], tests).disparity[0, 0] == 5.0
    view = folder.view(by_stem, keys["b2"], tests)
    assert view.disparity[0, 0] == 7.0 and view.discrepancy is None


def test_a_shared_left_stem_needs_the_pair_id(tmp_path):
    pairs = [_pair(tmp_path, "m1", "im0.png"), _pair(tmp_path, "m2", "im0.png")]
    root = _teacher(tmp_path, {"im0": np.ones((H, W), np.float32)})
    with pytest.raises(InputFileError, match=r"pair m1 .*expected m1\.\{pfm,png,npy\} \(its left image's stem 'im0'"):
        TeacherFolder.open(root).keys(pairs)


def test_every_folder_fault_is_one_line_naming_the_file(tmp_path):
    pair = _pair(tmp_path, "p1")
    with pytest.raises(InputFileError, match="no such teacher folder"):
        TeacherFolder.open(tmp_path / "absent")
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputFileError, match="holds no map"):
        TeacherFolder.open(tmp_path / "empty")
    root = _teacher(tmp_path, {"other": np.ones((H, W), np.float32)})
    with pytest.raises(InputFileError, match=r"no teacher map for pair p1 .*expected p1\.\{pfm,png,npy\} or p1_left"):
        TeacherFolder.open(root).keys([pair])
    np.save(root / "other.npy", np.ones((H, W), np.float32))
    with pytest.raises(InputFileError, match=r"two teacher maps for 'other': other\.npy and other\.pfm"):
        TeacherFolder.open(root)

    tests = TeacherParams(maps=str(root))
    for stem, bad, message in [("small", np.ones((H - 1, W), np.float32), r"small\.pfm: teacher map is 3x6 but"),
                               ("nan", np.full((H, W), np.nan, np.float32), r"nan\.pfm: 24 NaN pixel")]:
        write_pfm(root / f"{stem}.pfm", bad)
        folder = TeacherFolder(root=root, left={stem: root / f"{stem}.pfm"}, right={})
        with pytest.raises(InputFileError, match=message):
            folder.view(pair, stem, tests)
    folder = TeacherFolder(root=root, left={"p1": root / "other.npy"}, right={})
    with pytest.raises(InputFileError, match=r"right: no right-view teacher map for pair p1"):
        folder.view(pair, "p1", TeacherParams(maps=str(root), lrc_px=1.0))


def _prediction() -> Prediction:
    disparity = np.array([[10.0, 20.0, 30.0, 40.0]], dtype=np.float32)
    return Prediction(disparity, np.ones_like(disparity), np.array([[0.1, 0.1, 0.5, 0.1]], dtype=np.float32))


def _view(**tests: object) -> TeacherView:
    disparity = np.array([[10.5, 24.0, 30.0, np.inf]], dtype=np.float32)
    disparity[~np.isfinite(disparity)] = 0  # as read: inf is no label
    discrepancy = np.array([[0.2, 0.2, 3.0, 0.2]], dtype=np.float32)
    return TeacherView(disparity, discrepancy, TeacherParams(**tests))


def test_teacher_labels_are_the_teachers_disparity_where_every_switched_on_test_passes():
    prediction = _prediction()
    np.testing.assert_array_equal(label_from_prediction(prediction, "teacher", 0.2, teacher=_view()),
                                  [[10.5, 24.0, 30.0, 0.0]])
    np.testing.assert_array_equal(filter_mask(prediction, "teacher", 0.2, teacher=_view(agreement_px=1.0)),
                                  [[True, False, True, False]])
    np.testing.assert_array_equal(filter_mask(prediction, "teacher", 0.2, teacher=_view(area=True)),
                                  [[True, True, False, False]])
    np.testing.assert_array_equal(filter_mask(prediction, "teacher", 0.2, teacher=_view(lrc_px=1.0)),
                                  [[True, True, False, False]])
    both = filter_mask(prediction, "teacher", 0.2, teacher=_view(lrc_px=1.0, agreement_px=1.0, area=True))
    np.testing.assert_array_equal(both, [[True, False, False, False]])
    with pytest.raises(ConfigError, match="teacher maps"):
        filter_mask(prediction, "teacher", 0.2)


def test_the_teachers_own_left_right_check_comes_from_its_right_maps(tmp_path):
    pair = _pair(tmp_path, "p1")
    left = np.full((H, W), 2.0, np.float32)
    right = np.full((H, W), 2.0, np.float32)
    right[:, 1] = 5.0  # left pixels x = 3 match x − 2 = 1: they disagree by 3 px
    root = _teacher(tmp_path, {"p1": left}, {"p1": right})
    view = TeacherFolder.open(root).view(pair, "p1", TeacherParams(maps=str(root), lrc_px=1.0))
    assert np.isinf(view.discrepancy[:, :2]).all()  # their match falls outside the image
    np.testing.assert_allclose(view.discrepancy[:, 3], 3.0)
    np.testing.assert_allclose(view.discrepancy[:, [2, 4, 5]], 0.0)


def _round(tmp_path: Path, maps: dict[str, np.ndarray]) -> tuple[Path, list[StereoPair], TeacherParams]:
    pairs = []
    for name in ("t1", "t2"):
        pair = _pair(tmp_path, name)
        write_image(pair.left, _encoded_image(np.full((H, W), 30.0), np.full((H, W), 0.4)))
        write_image(pair.right, np.zeros((H, W, 3), np.float32))
        pairs.append(pair)
    predictions = tmp_path / "predictions"
    predict_pairs(Checkpoint(stereo=EncodedStereo()), pairs, predictions, "cpu")
    root = _teacher(tmp_path, maps)
    return predictions, pairs, TeacherParams(maps=str(root), agreement_px=2.0)


def test_a_teacher_round_writes_the_teachers_labels(tmp_path):
    teacher = np.full((H, W), 31.0, np.float32)
    teacher[0, 0] = 40.0  # disagrees with the network's 30 by more than 2 px
    predictions, pairs, tests = _round(tmp_path, {"t1": teacher, "t2": teacher})
    frame = write_round_labels(predictions, pairs, tmp_path / "labels", method="teacher", threshold=0.2,
                               round_name="r1", model_checksum="c", params_hash="p", teacher=tests)
    label = read_kitti_disparity(tmp_path / "labels" / "t1.png")
    assert label[0, 0] == 0 and np.allclose(label.ravel()[1:], 31.0)
    row = frame.set_index("pair_id").loc["t1"]
    assert row["filter"] == "teacher" and row["density"] == pytest.approx(1 - 1 / (H * W))
    network = np.round(30.0 / 300 * 255) / 255 * 300  # what the 8-bit image encodes
    assert row["uncertainty_kept_mean"] == pytest.approx(31.0 - network, abs=1e-3)  # |teacher − network|, kept


def test_a_missing_teacher_map_writes_nothing_and_keeps_the_last_labels(tmp_path):
    predictions, pairs, tests = _round(tmp_path, {"t1": np.full((H, W), 30.0, np.float32)})
    out = tmp_path / "labels"
    with pytest.raises(InputFileError, match=r"no teacher map for pair t2"):
        write_round_labels(predictions, pairs, out, method="teacher", threshold=0.2, round_name="r1",
                           model_checksum="c", params_hash="p", teacher=tests)
    assert not out.exists()
    write_round_labels(predictions, pairs[:1], out, method="teacher", threshold=0.2, round_name="r1",
                       model_checksum="c", params_hash="p", teacher=tests)
    before = read_label_table(out)
    write_pfm(Path(tests.maps) / "t2.pfm", np.full((H, W), np.nan, np.float32))
    with pytest.raises(InputFileError, match=r"t2\.pfm: 24 NaN pixel"):
        write_round_labels(predictions, pairs, out, method="teacher", threshold=0.2, round_name="r1",
                           model_checksum="c", params_hash="p", teacher=tests)
    pd.testing.assert_frame_equal(read_label_table(out), before)


def _params_with(tmp_path: Path, edit) -> Path:
    params = yaml.safe_load(FIXTURE_PARAMS.read_text())
    edit(params)
    path = tmp_path / "params.yaml"
    path.write_text(yaml.safe_dump(params))
    return path


def test_teacher_params_are_checked_before_any_work(tmp_path):
    def area_cut_above_one(params):
        params["rounds"]["r1"].update(filter="teacher", threshold=1.5)
        params["rounds"]["r1"]["teacher"]["area"] = True

    with pytest.raises(ConfigError, match=r"teacher\.area cuts U_area"):
        load_params(_params_with(tmp_path, area_cut_above_one))

    def final_round_teacher(params):
        final = sorted(params["rounds"])[-1]
        params["rounds"][final]["filter"] = "teacher"
        params["mono"].update(filter=None, threshold=None)

    with pytest.raises(ConfigError, match=r"mono\.filter: the monocular experiment .* cannot take a teacher"):
        load_params(_params_with(tmp_path, final_round_teacher))

    def negative_agreement(params):
        params["rounds"]["r1"]["teacher"]["agreement_px"] = -1

    with pytest.raises(ConfigError, match="agreement_px"):
        load_params(_params_with(tmp_path, negative_agreement))
