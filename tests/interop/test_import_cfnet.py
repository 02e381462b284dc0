"""`ucfnet import-cfnet`: CFNet's SceneFlow checkpoint → a ucfnet checkpoint.

The CFNet checkpoint is faked from the listing of CFNet's real state dict
(``tests/fixtures/cfnet_sceneflow_state_dict.tsv``: every name and shape), filled with seeded
random tensors, in the layout CFNet's ``main.py`` saves (``{"epoch", "model"}``, ``module.`` names).
"""

from __future__ import annotations

import hashlib
import math
import os
import re
from pathlib import Path

import pytest
import torch
import torch.nn.functional as F

from ucfnet.cli import main
from ucfnet.errors import CheckpointError, InputFileError
from ucfnet.interop.cfnet import CFNetCheckpointError, CFNetImport, convert_cfnet_state, import_cfnet
from ucfnet.io.checkpoints import Checkpoint, load_checkpoint, save_checkpoint
from ucfnet.models.ops.cost_volume import dense_combined_volume, sampled_combined_volume
from ucfnet.models.stereo.layers import Activation
from ucfnet.models.stereo.network import UCFNet

FIXTURE = Path(__file__).resolve().parents[1] / "fixtures" / "cfnet_sceneflow_state_dict.tsv"
BN_BUFFERS = ("running_mean", "running_var", "num_batches_tracked")

# CFNet modules with no ucfnet counterpart, and a word their reason must contain.
EXPECTED_UNUSED = {
    "combine1.combine3": "never run",
    "combine1.redir3": "never run",
    "classif0": "training-only",
    "classif1": "training-only",
    "confidence_classif0_s3": "training-only",
    "confidence_classifmid_s3": "training-only",
    "confidence_classif0_s2": "training-only",
    "confidence_classifmid_s2": "training-only",
}

# Hand-written pairs, one or more per kind of block (CFNet name without `module.` → ucfnet name).
SPOT_CHECKS = {
    "gamma_s3": "stage2.alpha",
    "beta_s3": "stage2.beta",
    "gamma_s2": "stage1.alpha",
    "beta_s2": "stage1.beta",
    "feature_extraction.firstconv.4.1.running_var": "features.stem.2.0.norm.running_var",
    "feature_extraction.layer2.0.conv1.0.0.weight": "features.encoder.0.conv1.0.conv.weight",
    "feature_extraction.layer4.0.downsample.0.weight": "features.encoder.2.shortcut.conv.weight",
    "feature_extraction.layer6.0.conv2.1.num_batches_tracked": "features.encoder.4.conv2.norm.num_batches_tracked",
    "feature_extraction.pyramid_pooling.path_module_list.0.cbr_unit.0.weight": "features.spp.paths.0.0.conv.weight",
    "feature_extraction.pyramid_pooling.path_module_list.1.cbr_unit.0.weight": "features.spp.paths.3.0.conv.weight",
    "feature_extraction.pyramid_pooling.path_module_list.2.cbr_unit.1.bias": "features.spp.paths.2.0.norm.bias",
    "feature_extraction.pyramid_pooling.path_module_list.3.cbr_unit.1.running_mean":
        "features.spp.paths.1.0.norm.running_mean",
    "feature_extraction.upconv6.1.0.weight": "features.up.4.1.0.conv.weight",
    "feature_extraction.iconv2.0.1.weight": "features.fuse.1.0.norm.weight",
    "feature_extraction.gw6.2.weight": "features.gwc_heads.5.1.weight",
    "feature_extraction.concat2.0.0.weight": "features.concat_heads.1.0.0.conv.weight",
    "dres1_6.2.1.running_mean": "regularizers.5.residual.1.norm.running_mean",
    "dres0_5.2.0.weight": "regularizers.4.enter.1.0.conv.weight",
    "combine1.conv1.weight": "fusion.down1.weight",
    "combine1.combine2.0.0.weight": "fusion.merge2.0.0.conv.weight",
    "combine1.conv9.0.weight": "fusion.up1.conv.weight",
    "combine1.redir1.1.running_var": "fusion.skip1.norm.running_var",
    "dres3.redir2.1.bias": "hourglass.skip2.norm.bias",
    "classif2.0.1.weight": "head.0.0.norm.weight",
    "confidence1_s3.2.0.weight": "stage2.regularizer.residual.1.conv.weight",
    "confidence2_s3.conv4.0.1.running_var": "stage2.hourglasses.0.down2.1.0.norm.running_var",
    "confidence3_s2.conv5.0.weight": "stage1.hourglasses.1.up2.conv.weight",
    "confidence_classif1_s2.0.1.num_batches_tracked": "stage1.head.0.0.norm.num_batches_tracked",
}
OUTPUT_CONVS = {"classif2.2.weight": "head.1.weight", "confidence_classif1_s3.2.weight": "stage2.head.1.weight",
                "confidence_classif1_s2.2.weight": "stage1.head.1.weight"}


@pytest.fixture(autouse=True)
def _one_thread() -> None:
    torch.set_num_threads(1)


def _listing() -> dict[str, tuple[int, ...]]:
    shapes = {}
    for line in FIXTURE.read_text().splitlines():
        if line.startswith("#"):
            continue
        name, shape = line.split("\t")
        shapes[name] = tuple(int(size) for size in shape.split("x")) if shape else ()
    return shapes


def _fake_tensor(name: str, shape: tuple[int, ...], generator: torch.Generator) -> torch.Tensor:
    """Random, but plausible enough for a finite forward: unit-ish BN statistics, fan-in scaled convs."""
    leaf = name.rpartition(".")[2]
    if leaf == "num_batches_tracked":
        return torch.tensor(12345)
    if leaf == "running_var":
        return torch.rand(shape, generator=generator) * 0.5 + 0.75
    if len(shape) >= 2:
        return torch.randn(shape, generator=generator) / math.sqrt(math.prod(shape[1:]))
    if leaf == "weight":
        return torch.rand(shape, generator=generator) * 0.5 + 0.5
    return torch.randn(shape, generator=generator) * 0.1


def _fake_cfnet_state() -> dict[str, torch.Tensor]:
    generator = torch.Generator().manual_seed(0)
    return {name: _fake_tensor(name, shape, generator) for name, shape in _listing().items()}


@pytest.fixture(scope="module")
def cfnet_state() -> dict[str, torch.Tensor]:
    """The fake CFNet state dict, names without `module.`."""
    return {name.removeprefix("module."): tensor for name, tensor in _fake_cfnet_state().items()}


@pytest.fixture(scope="module")
def cfnet_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("cfnet") / "sceneflow.ckpt"
    torch.save({"epoch": 19, "model": _fake_cfnet_state()}, path)
    return path


@pytest.fixture(scope="module")
def converted(cfnet_file: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[CFNetImport, Path]:
    out = tmp_path_factory.mktemp("converted") / "cfnet.pt"
    return import_cfnet(cfnet_file, out), out


@pytest.fixture(scope="module")
def images() -> tuple[torch.Tensor, torch.Tensor]:
    generator = torch.Generator().manual_seed(1)
    right = torch.rand(1, 3, 64, 128, generator=generator)
    return torch.roll(right, 4, dims=-1), right


@pytest.fixture(scope="module")
def loaded(converted, images) -> tuple[Checkpoint, dict[str, torch.Tensor]]:
    """The converted file loaded back, and its eval-mode outputs on a small pair."""
    torch.set_num_threads(1)
    checkpoint = load_checkpoint(converted[1])
    with torch.no_grad():
        outputs = checkpoint.stereo(*images)
    return checkpoint, outputs


def test_fixture_is_cfnets_sceneflow_state_dict() -> None:
    shapes = _listing()
    assert len(shapes) == 739 and all(name.startswith("module.") for name in shapes)
    parameters = sum(math.prod(s) for n, s in shapes.items() if n.rpartition(".")[2] not in BN_BUFFERS)
    assert parameters == 23_051_396


def test_every_tensor_cfnets_forward_uses_maps(converted, cfnet_state) -> None:
    result, _ = converted
    expected_unused = {name for name in cfnet_state if any(name.startswith(f"{m}.") for m in EXPECTED_UNUSED)}
    assert {u.name for u in result.unused} == expected_unused
    assert len(expected_unused) == 54
    for unused in result.unused:
        module = next(m for m in EXPECTED_UNUSED if unused.name.startswith(f"{m}."))
        assert EXPECTED_UNUSED[module] in unused.reason, unused
    state = result.state
    refinement = {name for name in state if name.startswith("refinement.")}
    assert {u.name for u in result.left_at_init} == refinement and len(refinement) == 26
    for left in result.left_at_init:
        expected = "identity" if left.name.startswith("refinement.residual.") else "no effect"
        assert "refinement" in left.reason and expected in left.reason, left
    assert len(result.mapped) == 685 == len(cfnet_state) - 54 == len(state) - 26
    assert set(result.mapped) == set(state) - refinement
    assert set(result.mapped.values()) == set(cfnet_state) - expected_unused
    for ucfnet_name, cfnet_name in result.mapped.items():
        assert state[ucfnet_name].shape == cfnet_state[cfnet_name].shape, (ucfnet_name, cfnet_name)


def test_spot_checked_tensors_are_copied(converted, cfnet_state) -> None:
    result, _ = converted
    state = result.state
    for cfnet_name, ucfnet_name in SPOT_CHECKS.items():
        assert result.mapped[ucfnet_name] == cfnet_name
        assert torch.equal(state[ucfnet_name], cfnet_state[cfnet_name]), ucfnet_name
    scalars = ("gamma_s3", "beta_s3", "gamma_s2", "beta_s2")
    assert result.scalars == {SPOT_CHECKS[cfnet]: cfnet_state[cfnet].item() for cfnet in scalars}


def test_output_convolutions_are_negated(converted, cfnet_state) -> None:
    result, _ = converted
    state = result.state
    for cfnet_name, ucfnet_name in OUTPUT_CONVS.items():
        assert result.mapped[ucfnet_name] == cfnet_name
        assert cfnet_state[cfnet_name].abs().sum() > 0
        assert torch.equal(state[ucfnet_name], -cfnet_state[cfnet_name])
        assert "negated" in result.transformed[ucfnet_name]
        assert f"{ucfnet_name.rpartition('.')[0]}.bias" not in state  # bias-free in both networks


def _shift(x: torch.Tensor, d: int) -> torch.Tensor:
    """x[..., x − d], zero where x < d."""
    out = torch.zeros_like(x)
    out[..., d:] = x[..., : x.shape[-1] - d]
    return out


def _group_mean(a: torch.Tensor, b: torch.Tensor, groups: int) -> torch.Tensor:
    batch, channels, height, width = a.shape
    return (a * b).view(batch, groups, channels // groups, height, width).mean(2)


def _cfnet_dense_volume(lg, rg, lc, rc, disparities: int, groups: int) -> torch.Tensor:
    """CFNet's channel order by definition: [gwc, concat_l, concat_r] per integer d, zero where x < d."""
    planes = []
    for d in range(disparities):
        seen = _shift(torch.ones_like(lc[:, :1]), d)
        planes.append(torch.cat((_group_mean(lg, _shift(rg, d), groups), lc * seen, _shift(rc, d)), dim=1))
    return torch.stack(planes, dim=2)


def _cfnet_sampled_volume(lg, rg, lc, rc, disparities: list[int], groups: int) -> torch.Tensor:
    """The cascade volume in CFNet's order, [gwc, concat_l, concat_r, d], for integer planes."""
    planes = []
    for d in disparities:
        hypothesis = torch.full_like(lc[:, :1], float(d))
        planes.append(torch.cat((_group_mean(lg, _shift(rg, d), groups), lc, _shift(rc, d), hypothesis), dim=1))
    return torch.stack(planes, dim=2)


@pytest.mark.parametrize(("ucfnet_name", "scale"), [("regularizers.3.enter.0.0.conv.weight", 3),
                                                    ("stage1.regularizer.enter.0.0.conv.weight", 1)])
def test_volume_entry_convs_read_ucfnets_channel_order(converted, cfnet_state, ucfnet_name, scale) -> None:
    result, _ = converted
    plan = result.network.features.plan[scale]
    generator = torch.Generator().manual_seed(scale)
    lg, rg = (torch.randn(1, plan.gwc_channels, 4, 12, generator=generator) for _ in range(2))
    lc, rc = (torch.randn(1, plan.concat_channels, 4, 12, generator=generator) for _ in range(2))
    if scale == 3:
        ours = dense_combined_volume(lg, rg, lc, rc, 4, plan.groups)
        theirs = _cfnet_dense_volume(lg, rg, lc, rc, 4, plan.groups)
    else:
        disparities = [0, 2, 3, 7]
        hypotheses = torch.tensor(disparities, dtype=torch.float32).view(1, -1, 1, 1).expand(1, 4, 4, 12)
        ours = sampled_combined_volume(lg, rg, lc, rc, hypotheses, plan.groups)
        theirs = _cfnet_sampled_volume(lg, rg, lc, rc, disparities, plan.groups)
    cfnet_weight = cfnet_state[result.mapped[ucfnet_name]]
    ucfnet_weight = result.state[ucfnet_name]
    expected = F.conv3d(theirs, cfnet_weight, padding=1)
    torch.testing.assert_close(F.conv3d(ours.contiguous(), ucfnet_weight, padding=1), expected, rtol=1e-4, atol=1e-5)
    # Without the reordering the same weights would read the wrong channels.
    assert not torch.allclose(F.conv3d(ours.contiguous(), cfnet_weight, padding=1), expected, atol=1e-2)


def test_checkpoint_loads_and_matches_a_directly_loaded_network(converted, loaded, cfnet_file, images) -> None:
    result, _ = converted
    checkpoint, ours = loaded
    net = checkpoint.stereo
    assert isinstance(net, UCFNet) and not net.training
    # CFNet's weights come with the paper's σ read-out (the 1/2 stage's), whatever the profile's is.
    assert net.config == {"max_disp": 256, "width": 1.0, "activation": "mish", "cascade_planes": [16, 12],
                          "refinement": True, "pixel_uncertainty": "final_stage"}
    meta = checkpoint.meta
    assert meta["source_file"] == str(cfnet_file)
    assert meta["source_sha256"] == hashlib.sha256(cfnet_file.read_bytes()).hexdigest()
    assert meta["activation"] == "mish" and meta["source_epoch"] == 19 and meta["mapped_tensors"] == 685
    assert [u["name"] for u in meta["cfnet_unused"]] == [u.name for u in result.unused]
    assert [u["reason"] for u in meta["ucfnet_left_at_init"]] == [u.reason for u in result.left_at_init]

    direct = UCFNet(max_disp=256, width=1.0)
    missing, unexpected = direct.load_state_dict({name: result.state[name] for name in result.mapped}, strict=False)
    # (batch norm fills a missing num_batches_tracked itself, so load_state_dict does not list it)
    left = {u.name for u in result.left_at_init if not u.name.endswith(".num_batches_tracked")}
    assert set(missing) == left and not unexpected
    direct.eval()
    with torch.no_grad():
        theirs = direct(*images)
    for key in ("disparity", "disparity_unrefined", "uncertainty"):
        assert ours[key].shape == (1, 64, 128) and torch.isfinite(ours[key]).all()
        torch.testing.assert_close(ours[key], theirs[key], rtol=1e-5, atol=1e-4)


def test_refinement_starts_as_the_identity(loaded) -> None:
    checkpoint, outputs = loaded
    refinement = checkpoint.stereo.refinement
    assert refinement is not None
    assert not refinement.residual.weight.any() and not refinement.residual.bias.any()
    assert outputs["disparity_unrefined"].std() > 0
    torch.testing.assert_close(outputs["disparity"], outputs["disparity_unrefined"], rtol=0, atol=1e-5)


def test_relu_variant_builds_a_relu_network(cfnet_state, tmp_path: Path) -> None:
    result = convert_cfnet_state(cfnet_state, activation="relu")
    out = save_checkpoint(tmp_path / "relu.pt", stereo=result.network, meta=result.meta())
    checkpoint = load_checkpoint(out)
    assert checkpoint.stereo.config["activation"] == "relu" and checkpoint.meta["activation"] == "relu"
    assert {m.kind for m in checkpoint.stereo.modules() if isinstance(m, Activation)} == {"relu"}


def _write(path: Path, payload: object) -> Path:
    torch.save(payload, path)
    return path


def _ucfnet_checkpoint(path: Path) -> Path:
    return save_checkpoint(path, stereo=UCFNet(max_disp=32, width=0.125))


def _not_a_torch_file(path: Path) -> Path:
    path.write_bytes(b"not a checkpoint at all")
    return path


WRONG = {
    "ucfnet checkpoint": (_ucfnet_checkpoint, "ucfnet checkpoint already"),
    "no model key": (lambda p: _write(p, {"state_dict": {"module.gamma_s3": torch.zeros(1)}}), "'model'"),
    "not a dict": (lambda p: _write(p, torch.zeros(3)), "'model'"),
    "model not a state dict": (lambda p: _write(p, {"model": [torch.zeros(1)]}), "not a state dict"),
    "entry not a tensor": (lambda p: _write(p, {"model": {"module.gamma_s3": 0.5}}), "module.gamma_s3"),
    "wrong shape": (
        lambda p: _write(p, {"model": {"module.gamma_s3": torch.zeros(1), "module.dres0.0.0.weight":
                                       torch.zeros(32, 40, 3, 3, 3)}}),
        "module.dres0.0.0.weight has shape 32x40x3x3x3",
    ),
    "unknown tensor": (lambda p: _write(p, {"model": {"module.fc.weight": torch.zeros(4, 4)}}), "module.fc.weight"),
    "not a torch file": (_not_a_torch_file, "could not be read by torch.load(weights_only=True)"),
}


@pytest.mark.parametrize("case", list(WRONG))
def test_a_file_that_is_not_cfnets_is_one_clear_error(case: str, tmp_path: Path) -> None:
    make, words = WRONG[case]
    path = make(tmp_path / "input.ckpt")
    out = tmp_path / "out.pt"
    with pytest.raises(CFNetCheckpointError) as info:
        import_cfnet(path, out)
    message = str(info.value)
    assert isinstance(info.value, CheckpointError)
    assert str(path) in message and words in message and "\n" not in message
    assert sorted(p.name for p in tmp_path.iterdir()) == ["input.ckpt"]


def test_a_missing_cfnet_tensor_is_named(cfnet_state) -> None:
    incomplete = {name: t for name, t in cfnet_state.items() if name != "confidence3_s3.redir1.1.running_var"}
    with pytest.raises(CFNetCheckpointError, match=r"module\.confidence3_s3\.redir1\.1\.running_var .* missing"):
        convert_cfnet_state(incomplete, source="incomplete.ckpt")


def test_a_tensor_of_the_wrong_dtype_or_with_nans_is_refused(cfnet_state) -> None:
    for name, bad in (("dres0.0.1.num_batches_tracked", torch.tensor(1.5)),
                      ("dres0.0.1.running_var", torch.full((32,), float("nan")))):
        with pytest.raises(CFNetCheckpointError, match=re.escape(f"module.{name}")):
            convert_cfnet_state({**cfnet_state, name: bad}, source="bad.ckpt")


def test_pickled_python_objects_are_refused_not_run(tmp_path: Path) -> None:
    marker = tmp_path / "created-by-unpickling"

    class Trap:
        def __reduce__(self):
            return os.makedirs, (str(marker),)

    path = _write(tmp_path / "trap.ckpt", {"model": {"module.gamma_s3": Trap()}})
    with pytest.raises(CFNetCheckpointError, match="weights_only=True") as info:
        import_cfnet(path, tmp_path / "out.pt")
    assert "os.makedirs" in str(info.value)
    assert not marker.exists()


def test_cli_prints_the_mapping_and_writes_a_loadable_checkpoint(cfnet_file, tmp_path: Path, capsys) -> None:
    out = tmp_path / "runs" / "cfnet.pt"
    assert main(["import-cfnet", str(cfnet_file), "--out", str(out), "--activation", "mish"]) == 0
    printed = capsys.readouterr().out
    assert "685 of 739 CFNet tensors → 685 of 711 ucfnet tensors" in printed
    assert "CFNet tensors with no ucfnet counterpart (54)" in printed
    assert "ucfnet tensors left at initialisation (26)" in printed
    for name in ("combine1.combine3.0.1.num_batches_tracked", "classif1.2.weight", "confidence_classifmid_s2.2.weight",
                 "refinement.residual.bias", "refinement.encode.0.0.conv.weight"):
        row = next(line for line in printed.splitlines() if line.split()[:1] == [name])
        assert len(row.split()) > 3, row  # a reason follows the name
    assert load_checkpoint(out).meta["source"] == "cfnet"


def test_cli_error_is_one_line_and_writes_nothing(tmp_path: Path, capsys) -> None:
    path = _write(tmp_path / "other.ckpt", {"weights": {}})
    out = tmp_path / "cfnet.pt"
    assert main(["import-cfnet", str(path), "--out", str(out)]) == 2
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("ucfnet import-cfnet: error: ") and str(path) in lines[0]
    assert captured.out == ""
    assert sorted(p.name for p in tmp_path.iterdir()) == ["other.ckpt"]


@pytest.mark.parametrize("where", ["directory", "under a file"])
def test_cli_refuses_an_out_it_cannot_write(where: str, cfnet_file, tmp_path: Path, capsys) -> None:
    (tmp_path / "folder").mkdir()
    (tmp_path / "file").write_text("x")
    out = tmp_path / "folder" if where == "directory" else tmp_path / "file" / "cfnet.pt"
    assert main(["import-cfnet", str(cfnet_file), "--out", str(out)]) == 2
    line = capsys.readouterr().err.strip()
    assert "\n" not in line and f"--out {out}" in line
    assert ("is a directory" if where == "directory" else "is not a directory") in line
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file", "folder"]
    assert not any((tmp_path / "folder").iterdir())


def test_library_refuses_an_out_that_is_the_source(cfnet_file) -> None:
    with pytest.raises(InputFileError, match="is the CFNet checkpoint"):
        import_cfnet(cfnet_file, cfnet_file)
