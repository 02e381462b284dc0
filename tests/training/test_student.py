"""`ucfnet student`: a checkpoint's network at fewer cascade planes, the start of a distillation's faster student."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
import yaml

from stages.pretrain import initial_model
from ucfnet.cli import main as cli_main
from ucfnet.config import parse_params
from ucfnet.errors import CheckpointError
from ucfnet.io.checkpoints import load_checkpoint, save_checkpoint
from ucfnet.io.checksums import file_checksum
from ucfnet.models.area.network import AreaUncertaintyNet
from ucfnet.models.stereo.network import UCFNet
from ucfnet.training.student import replanned, write_student_start

TINY = Path(__file__).resolve().parents[1] / "fixtures" / "params_tiny.yaml"
MAX_DISP = 32


@pytest.fixture(scope="module")
def source(tmp_path_factory: pytest.TempPathFactory) -> Path:
    torch.manual_seed(0)
    stereo = UCFNet(max_disp=MAX_DISP, width=0.125, cascade_planes=(16, 12)).train()
    with torch.no_grad():  # batch-norm statistics of a real input, as a trained network has
        stereo(torch.rand(1, 3, 64, 96), torch.rand(1, 3, 64, 96))
    area = AreaUncertaintyNet(width=0.125, disparity_scale=MAX_DISP)
    return save_checkpoint(tmp_path_factory.mktemp("student") / "teacher.pt", stereo=stereo.eval(), area=area,
                           meta={"steps": 1234})


def _pair() -> tuple[torch.Tensor, torch.Tensor]:
    generator = torch.Generator().manual_seed(1)
    left = torch.rand(1, 3, 64, 96, generator=generator)
    return left, torch.roll(left, -3, dims=3)


def test_the_student_keeps_every_weight_at_its_planes_and_predicts_otherwise(source: Path, tmp_path: Path) -> None:
    start = write_student_start(source, tmp_path / "student.pt", (4, 4))
    assert (start.source_planes, start.planes, start.steps) == ([16, 12], [4, 4], 1234)
    teacher, student = load_checkpoint(source), load_checkpoint(start.path)
    assert student.stereo.config["cascade_planes"] == [4, 4] and student.area is None
    assert student.meta["steps"] == 1234 and student.meta["student_of_sha256"] == file_checksum(source)
    assert student.meta["source_cascade_planes"] == [16, 12]
    for name, value in teacher.stereo.state_dict().items():
        assert torch.equal(student.stereo.state_dict()[name], value), name
    left, right = _pair()
    with torch.inference_mode():
        fewer = student.stereo(left, right)["disparity"]
        back = replanned(student.stereo, (16, 12))(left, right)["disparity"]
        full = teacher.stereo(left, right)["disparity"]
    assert not torch.allclose(fewer, full, atol=1e-3)  # the planes change the prediction, not the weights
    torch.testing.assert_close(back, full)


def test_rounds_start_from_the_student_at_its_planes(source: Path, tmp_path: Path) -> None:
    path = write_student_start(source, tmp_path / "student.pt", (4, 4)).path
    data = yaml.safe_load(TINY.read_text())
    data["model"].update(max_disp=MAX_DISP, width=0.125, cascade_planes=[4, 4], refinement=True)
    data["pretrain"].update(init_checkpoint=str(path), init_format="ucfnet")
    model = initial_model(parse_params(data))
    assert model.config["cascade_planes"] == [4, 4]


def test_the_cli_writes_the_student_and_refuses_in_one_line(source: Path, tmp_path: Path, capsys) -> None:
    out = tmp_path / "student.pt"
    assert cli_main(["student", "--checkpoint", str(source), "--cascade-planes", "8", "4", "--out", str(out)]) == 0
    assert "at cascade planes [8, 4] (was [16, 12])" in capsys.readouterr().out
    assert load_checkpoint(out).stereo.config["cascade_planes"] == [8, 4]
    before = file_checksum(source)
    for argv, says in (
        (["--cascade-planes", "4", "6", "--out", str(tmp_path / "odd.pt")], "multiple of 4"),
        (["--cascade-planes", "4", "4", "--out", str(source)], "the same file as --checkpoint"),
    ):
        assert cli_main(["student", "--checkpoint", str(source), *argv]) == 2
        err = capsys.readouterr().err.strip()
        assert says in err and len(err.splitlines()) == 1
    assert not (tmp_path / "odd.pt").exists() and file_checksum(source) == before


def test_the_student_without_its_refinement_is_the_cascade_of_the_same_weights(source: Path, tmp_path: Path) -> None:
    start = write_student_start(source, tmp_path / "bare.pt", (4, 4), refinement=False)
    assert not start.refinement
    teacher, bare = load_checkpoint(source).stereo, load_checkpoint(start.path).stereo
    assert bare.refinement is None and bare.config["refinement"] is False
    dropped = set(teacher.state_dict()) - set(bare.state_dict())
    assert dropped == {name for name in teacher.state_dict() if name.startswith("refinement.")}
    left, right = _pair()
    with torch.inference_mode():
        cascade = replanned(teacher, (4, 4))(left, right)["disparity_unrefined"]
        torch.testing.assert_close(bare(left, right)["disparity"], cascade)
    with pytest.raises(CheckpointError, match="no refinement module to keep"):
        replanned(bare, (4, 4), refinement=True)
