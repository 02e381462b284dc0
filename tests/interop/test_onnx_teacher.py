"""``ucfnet teach``: an ONNX stereo model's maps as a teacher folder, on small hand-built graphs."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from ucfnet.cli import main
from ucfnet.config import TeacherParams
from ucfnet.data.formats import read_pfm, write_image
from ucfnet.data.pairs import StereoPair
from ucfnet.errors import InputFileError
from ucfnet.interop.onnx_teacher import OnnxTeacher, OnnxTeacherSpec, write_teacher_maps
from ucfnet.pseudo_labels.teacher_maps import TeacherFolder

onnx = pytest.importorskip("onnx")
pytest.importorskip("onnxruntime")
from onnx import TensorProto, helper  # noqa: E402

H, W = 5, 7


def _graph(path: Path, size: tuple[object, object] = ("h", "w"), body: str = "mean") -> Path:
    """disparity (1, H, W) = 10 · the left image's channel mean (``mean``), or log of −1 (``nan``)."""
    inputs = [helper.make_tensor_value_info(name, TensorProto.FLOAT, [1, 3, *size]) for name in ("im_l", "im_r")]
    nodes = [helper.make_node("ReduceMean", ["im_l"], ["m"], axes=[1], keepdims=0),
             helper.make_node("Constant", [], ["ten"], value=helper.make_tensor("ten", TensorProto.FLOAT, [], [10.0]))]
    if body == "mean":
        nodes.append(helper.make_node("Mul", ["m", "ten"], ["disp"]))
    else:
        nodes += [helper.make_node("Neg", ["ten"], ["minus"]), helper.make_node("Log", ["minus"], ["l"]),
                  helper.make_node("Add", ["m", "l"], ["disp"])]
    nodes.append(helper.make_node("Identity", ["m"], ["extra"]))
    outputs = [helper.make_tensor_value_info("disp", TensorProto.FLOAT, [1, *size]),
               helper.make_tensor_value_info("extra", TensorProto.FLOAT, [1, *size])]
    model = helper.make_model(helper.make_graph(nodes, "teacher", inputs, outputs),
                              opset_imports=[helper.make_opsetid("", 13)])
    model.ir_version = 8
    onnx.save(model, path)
    return path


def _pair(tmp_path: Path, name: str, value: float) -> StereoPair:
    left, right = tmp_path / f"{name}_left.png", tmp_path / f"{name}_right.png"
    write_image(left, np.full((H, W, 3), value, np.float32))
    write_image(right, np.full((H, W, 3), 0.2, np.float32))
    return StereoPair(name, "test", "target", "train", left, right, None, None, H, W)


def test_maps_are_the_models_output_at_the_pairs_size(tmp_path):
    pairs = [_pair(tmp_path, "a", 0.4), _pair(tmp_path, "b", 0.8)]
    teacher = OnnxTeacher(_graph(tmp_path / "t.onnx"), OnnxTeacherSpec(multiple=4))
    record = write_teacher_maps([teacher], pairs, tmp_path / "maps", right_view=True)
    left = read_pfm(tmp_path / "maps" / "a.pfm")
    assert left.shape == (H, W)  # padded to 8x8 for the graph, cropped back
    np.testing.assert_allclose(left, np.round(0.4 * 255) / 255 * 10, atol=1e-4)
    np.testing.assert_allclose(read_pfm(tmp_path / "maps" / "right" / "b.pfm"), np.round(0.2 * 255) / 255 * 10,
                               atol=1e-4)  # the mirrored, swapped pair: its "left" is the right image
    saved = json.loads((tmp_path / "maps" / "teacher.json").read_text())
    spec = saved["models"][0]["spec"]
    assert spec["left_input"] == "im_l" and spec["output"] == "disp" and saved["n_pairs"] == 2
    assert "seconds" not in saved and record["seconds"] >= 0
    folder = TeacherFolder.open(tmp_path / "maps")
    view = folder.view(pairs[0], folder.keys(pairs)["a"], TeacherParams(maps=str(tmp_path / "maps"), lrc_px=1.0))
    assert view.discrepancy is not None


def test_the_description_changes_what_is_read(tmp_path):
    pair = _pair(tmp_path, "a", 0.4)
    seen = np.round(0.4 * 255) / 255
    model = _graph(tmp_path / "t.onnx")
    byte = OnnxTeacher(model, OnnxTeacherSpec(normalise="byte", sign=-1, output="extra"))
    np.testing.assert_allclose(byte.pair_maps(pair, False)[0], -seen * 255, rtol=1e-5)
    imagenet = OnnxTeacher(model, OnnxTeacherSpec(normalise="imagenet", left_input="im_r", right_input="im_l"))
    right_seen = np.round(0.2 * 255) / 255
    expected = 10 * np.mean((right_seen - np.array([0.485, 0.456, 0.406])) / np.array([0.229, 0.224, 0.225]))
    np.testing.assert_allclose(imagenet.pair_maps(pair, False)[0], expected, rtol=1e-4)


def test_every_wrong_description_is_one_line_naming_the_model(tmp_path):
    pair = _pair(tmp_path, "a", 0.4)
    model = _graph(tmp_path / "t.onnx")
    with pytest.raises(InputFileError, match=r"t\.onnx: no output named 'depth' \(the graph's outputs: disp, extra\)"):
        OnnxTeacher(model, OnnxTeacherSpec(output="depth"))
    with pytest.raises(InputFileError, match="no such ONNX model"):
        OnnxTeacher(tmp_path / "absent.onnx", OnnxTeacherSpec())
    (tmp_path / "junk.onnx").write_bytes(b"not a graph")
    with pytest.raises(InputFileError, match=r"junk\.onnx: onnxruntime cannot load it"):
        OnnxTeacher(tmp_path / "junk.onnx", OnnxTeacherSpec())
    small = OnnxTeacher(_graph(tmp_path / "small.onnx", size=(4, 4)), OnnxTeacherSpec())
    with pytest.raises(InputFileError, match=r"a 5x7 image does not fit the graph's fixed 4x4 input"):
        small.pair_maps(pair, False)
    out = tmp_path / "maps"
    with pytest.raises(InputFileError, match=r"5x7 image fits none of the teacher graphs \(small\.onnx 4x4\)"):
        write_teacher_maps([small], [pair], out)
    broken = OnnxTeacher(_graph(tmp_path / "nan.onnx", body="nan"), OnnxTeacherSpec())
    with pytest.raises(InputFileError, match=r"nan\.onnx: non-finite disparity for pair a"):
        write_teacher_maps([broken], [pair], out)
    assert not out.exists()


def test_graphs_of_fixed_sizes_share_out_the_pairs(tmp_path):
    pair = _pair(tmp_path, "a", 0.4)
    graphs = [OnnxTeacher(_graph(tmp_path / f"g{h}.onnx", size=(h, w)), OnnxTeacherSpec())
              for h, w in [(4, 4), (16, 16), (8, 8)]]
    record = write_teacher_maps(graphs, [pair], tmp_path / "maps")
    assert record["pairs"][0]["model"] == "g8.onnx"  # the smallest that holds 5x7
    np.testing.assert_allclose(read_pfm(tmp_path / "maps" / "a.pfm"), np.round(0.4 * 255) / 255 * 10, atol=1e-4)


def test_the_cli_writes_a_folder_for_a_dataset(tmp_path, capsys):
    images = tmp_path / "cam"
    for side in ("left", "right"):
        (images / side).mkdir(parents=True)
        write_image(images / side / "000.png", np.full((H, W, 3), 0.4, np.float32))
    model = _graph(tmp_path / "t.onnx")
    code = main(["teach", "--onnx", str(model), "--dataset", f"pairs:{images}", "--out", str(tmp_path / "maps"),
                 "--multiple", "8"])
    assert code == 0
    assert "1 pairs' left-view maps" in capsys.readouterr().out
    assert len(list((tmp_path / "maps").glob("*.pfm"))) == 1
    assert main(["teach", "--onnx", str(tmp_path / "absent.onnx"), "--dataset", f"pairs:{images}",
                 "--out", str(tmp_path / "maps2")]) == 2
    assert "no such ONNX model" in capsys.readouterr().err
