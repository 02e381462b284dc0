"""``ucfnet teach``: an ONNX stereo model, run by onnxruntime, as a teacher: its maps written to a folder.

The folder is what a round's ``teacher.maps`` reads (:mod:`ucfnet.pseudo_labels.teacher_maps`): one
``<pair_id>.pfm`` per pair at the pair's input resolution and, with ``right_view``, a ``right/``
folder of right-view maps (the model run on the mirrored, swapped pair) for the teacher's own
left-right check. It is replaced as a whole (atomically), and ``teacher.json`` inside records the
model's SHA-256, the description below and every pair, so a DVC stage around the command is cached by
the model file and its description.

A model is described by :class:`OnnxTeacherSpec`: the names of its two image inputs (default: the
graph's first two) and of its disparity output (default: the first), how it wants the pixels
(``unit``: RGB in [0, 1], as ``ucfnet export`` graphs do; ``byte``: [0, 255]; ``imagenet``: ([0, 1] −
mean) / std), the multiple its free input dimensions need, and the sign of its output (−1 for models
that return the horizontal flow, which is negative disparity). Each image is padded at the bottom and
right by edge replication, to that multiple, or to the graph's own size where its dimensions are
fixed; the map is cropped back. Several graphs of fixed sizes (``ucfnet export`` writes one size a
graph) share out the pairs: each pair goes to a graph of free size if there is one, else to the
smallest that holds it. A pair with a ``?scale=`` is seen at that scale and its map returned at the
input resolution. A wrong description (an unknown name, an input not 1×3×H×W, an image larger
than a fixed graph) and a non-finite map are one error naming the model, before or without any
folder being written.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Literal

import numpy as np
from tqdm import tqdm

from ucfnet.data.formats import write_pfm
from ucfnet.data.pairs import StereoPair
from ucfnet.data.rescale import scaled_size
from ucfnet.errors import InputFileError, UCFNetError
from ucfnet.inference.store import file_stem
from ucfnet.interop.onnx_export import onnx_session
from ucfnet.interop.teacher_run import pair_maps
from ucfnet.io.atomic import atomic_directory
from ucfnet.io.checksums import file_checksum
from ucfnet.pseudo_labels.teacher_maps import RIGHT_FOLDER

PathLike = str | os.PathLike[str]

Normalise = Literal["unit", "byte", "imagenet"]
NORMALISATIONS: tuple[str, ...] = ("unit", "byte", "imagenet")
IMAGENET_MEAN = np.array([0.485, 0.456, 0.406], dtype=np.float32)
IMAGENET_STD = np.array([0.229, 0.224, 0.225], dtype=np.float32)
#: the record ``teacher.json`` inside a written folder
TEACHER_RECORD = "teacher.json"


@dataclass(frozen=True)
class OnnxTeacherSpec:
    """How to feed an ONNX stereo model and read its disparity (None: the graph's first names)."""

    left_input: str | None = None
    right_input: str | None = None
    output: str | None = None
    normalise: Normalise = "unit"
    multiple: int = 32
    sign: int = 1


class OnnxTeacher:
    """A session over ``model`` with its names resolved and its inputs checked against ``spec``."""

    def __init__(self, model: PathLike, spec: OnnxTeacherSpec, threads: int = 0) -> None:
        self.path = Path(model)
        if not self.path.is_file():
            raise InputFileError(f"{self.path}: no such ONNX model (expected a .onnx stereo model)")
        if spec.normalise not in NORMALISATIONS:
            raise InputFileError(f"{self.path}: normalisation {spec.normalise!r} is unknown (expected one of"
                                 f" {', '.join(NORMALISATIONS)})")
        if spec.multiple < 1 or spec.sign not in (1, -1):
            raise InputFileError(f"{self.path}: size multiple {spec.multiple} and sign {spec.sign} (expected a"
                                 " positive multiple and a sign of 1 or -1)")
        try:
            self.session = onnx_session(self.path, threads)
        except UCFNetError:  # onnxruntime missing: the export extra's one line
            raise
        except Exception as error:  # onnxruntime raises its own types for a file it cannot load
            raise InputFileError(f"{self.path}: onnxruntime cannot load it ({error})") from None
        self.spec = spec
        inputs = {node.name: node for node in self.session.get_inputs()}
        outputs = [node.name for node in self.session.get_outputs()]
        names = list(inputs)
        if len(names) < 2:
            raise InputFileError(f"{self.path}: the graph has {len(names)} input(s); a stereo model needs two")
        self.left_name = self._known(spec.left_input or names[0], names, "input")
        self.right_name = self._known(spec.right_input or names[1], names, "input")
        self.output_name = self._known(spec.output or outputs[0], outputs, "output")
        self.fixed_size: tuple[int, int] | None = None
        for name in (self.left_name, self.right_name):
            shape = inputs[name].shape
            if len(shape) != 4 or shape[1] not in (3, "3"):
                raise InputFileError(f"{self.path}: input {name!r} has shape {shape} (expected 1x3xHxW RGB)")
            if isinstance(shape[2], int) and isinstance(shape[3], int):
                self.fixed_size = (shape[2], shape[3])

    def _known(self, name: str, names: Sequence[str], kind: str) -> str:
        if name not in names:
            raise InputFileError(f"{self.path}: no {kind} named {name!r} (the graph's {kind}s: {', '.join(names)})")
        return name

    def fits(self, height: int, width: int) -> bool:
        """Whether a ``height``×``width`` image fits the graph (always, where its size is free)."""
        return self.fixed_size is None or (height <= self.fixed_size[0] and width <= self.fixed_size[1])

    def _padded_size(self, height: int, width: int) -> tuple[int, int]:
        if self.fixed_size is not None:
            if height > self.fixed_size[0] or width > self.fixed_size[1]:
                raise InputFileError(f"{self.path}: a {height}x{width} image does not fit the graph's fixed"
                                     f" {self.fixed_size[0]}x{self.fixed_size[1]} input (export it at a larger"
                                     " size, or see the pair at a ?scale=)")
            return self.fixed_size
        multiple = self.spec.multiple
        return -(-height // multiple) * multiple, -(-width // multiple) * multiple

    def _feed(self, image: np.ndarray, size: tuple[int, int]) -> np.ndarray:
        if self.spec.normalise == "byte":
            image = image * 255.0
        elif self.spec.normalise == "imagenet":
            image = (image - IMAGENET_MEAN) / IMAGENET_STD
        pad = ((0, size[0] - image.shape[0]), (0, size[1] - image.shape[1]), (0, 0))
        padded = np.pad(image, pad, mode="edge")
        return np.ascontiguousarray(padded.transpose(2, 0, 1)[None], dtype=np.float32)

    def disparity(self, left: np.ndarray, right: np.ndarray) -> np.ndarray:
        """The model's left-view disparity for H×W×3 float RGB images in [0, 1], as an H×W float32 map."""
        height, width = left.shape[:2]
        size = self._padded_size(height, width)
        feed = {self.left_name: self._feed(left, size), self.right_name: self._feed(right, size)}
        (value,) = self.session.run([self.output_name], feed)
        value = np.asarray(value, dtype=np.float32)
        while value.ndim > 2 and value.shape[0] == 1:
            value = value[0]
        if value.shape != size:
            raise InputFileError(f"{self.path}: output {self.output_name!r} has shape {value.shape} for a"
                                 f" {size[0]}x{size[1]} input (expected a disparity map of the input's size)")
        return np.ascontiguousarray(self.spec.sign * value[:height, :width])

    def pair_maps(self, pair: StereoPair, right_view: bool) -> tuple[np.ndarray, np.ndarray | None]:
        """The pair's left-view map (and right-view map), at its input resolution, seen at its scale."""
        left_map, right_map = pair_maps(pair, self.disparity, right_view)
        for disparity in (left_map, right_map):
            if disparity is not None and not np.isfinite(disparity).all():
                raise InputFileError(f"{self.path}: non-finite disparity for pair {pair.pair_id} ({pair.left});"
                                     f" check its description ({self.output_name!r}, {self.spec.normalise})")
        return left_map, right_map


def teacher_for(teachers: Sequence[OnnxTeacher], pair: StereoPair) -> OnnxTeacher:
    """The graph that labels ``pair``: one of free size, else the smallest fixed one that holds it."""
    height, width = scaled_size(pair.height, pair.width, pair.scale)
    fitting = [teacher for teacher in teachers if teacher.fits(height, width)]
    if not fitting:
        sizes = ", ".join(f"{t.path.name} {t.fixed_size[0]}x{t.fixed_size[1]}" for t in teachers if t.fixed_size)
        raise InputFileError(f"{pair.left}: its {height}x{width} image fits none of the teacher graphs ({sizes});"
                             " export one at its size, or see the dataset at a ?scale=")
    return min(fitting, key=lambda t: 0 if t.fixed_size is None else t.fixed_size[0] * t.fixed_size[1])


def write_teacher_maps(teachers: Sequence[OnnxTeacher], pairs: Sequence[StereoPair], out_dir: PathLike, *,
                       right_view: bool = False) -> dict:
    """Run the ``teachers`` over ``pairs`` into ``out_dir`` (replaced as a whole): the record it writes, and
    the seconds it took (not in the record, so the same models on the same pairs write the same folder).
    Every pair's graph is chosen (:func:`teacher_for`) before any map is made."""
    if not pairs:
        raise InputFileError(f"{out_dir}: no pairs to teach (the dataset is empty)")
    start = time.perf_counter()
    chosen = [teacher_for(teachers, pair) for pair in pairs]
    record_pairs = []
    with atomic_directory(out_dir) as tmp:
        if right_view:
            (tmp / RIGHT_FOLDER).mkdir()
        for pair, teacher in tqdm(list(zip(pairs, chosen)), desc="teacher maps", unit="pair", disable=None):
            left_map, right_map = teacher.pair_maps(pair, right_view)
            name = f"{file_stem(pair.pair_id)}.pfm"
            write_pfm(tmp / name, left_map)
            if right_map is not None:
                write_pfm(tmp / RIGHT_FOLDER / name, right_map)
            record_pairs.append({"pair_id": pair.pair_id, "left": str(pair.left), "map": name,
                                 "model": teacher.path.name})
        record = {
            "models": [{"model": str(t.path), "sha256": file_checksum(t.path), "fixed_size": t.fixed_size,
                        "spec": {**asdict(t.spec), "left_input": t.left_name, "right_input": t.right_name,
                                 "output": t.output_name}} for t in teachers],
            "right_view": right_view, "n_pairs": len(record_pairs), "pairs": record_pairs,
        }
        (tmp / TEACHER_RECORD).write_text(json.dumps(record, indent=2) + "\n", encoding="utf-8")
    return {**record, "seconds": time.perf_counter() - start}
