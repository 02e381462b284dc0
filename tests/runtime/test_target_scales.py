"""The scale a stage sees a target at: ``?scale=auto`` chosen once by target_manifests and kept in the
manifest, a ``pairs:`` drop folder with no pair yet as a target of no pairs, and the stages' own bound
(a scale at which an image falls below the network's 32 px is one line naming the smallest scale)."""

from __future__ import annotations

import functools
import shutil
from pathlib import Path

import pytest
import yaml

from ucfnet.config import parse_params
from ucfnet.data.manifest import read_auto_scale
from ucfnet.data.prepare import write_manifests
from ucfnet.data.specs import manifest_path, spec_name
from ucfnet.data.synthetic import generate_synthetic_domain
from ucfnet.data.target_checks import auto_scale, estimate_disparity_range, suggested_scale
from ucfnet.errors import ConfigError, DatasetError
from ucfnet.pseudo_labels.ledger import target_scales
from ucfnet.runtime.datasets import dataset_pairs, target_pairs_by_spec
from ucfnet.spec_options import SpecOptions, split_options

TINY = Path(__file__).resolve().parents[1] / "fixtures" / "params_tiny.yaml"
MAX_DISP = 32


@pytest.fixture(scope="module")
def camera(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """``pairs:`` layout, 2 pairs of 96x192 with disparities of 30-60 px: beyond max_disp 32 at scale 1."""
    root = tmp_path_factory.mktemp("camera")
    scenes = generate_synthetic_domain(root / "mb", "target", 2, 96, 192, max_disparity=60.0, min_disparity=30.0,
                                       seed=5)
    for side, name in (("left", "im0.png"), ("right", "im1.png")):
        (root / "cam" / side).mkdir(parents=True)
        for index, scene in enumerate(scenes):
            shutil.copy2(scene / name, root / "cam" / side / f"f{index}.png")
    return root


def _params(targets: list[str], **sections: dict[str, object]):
    """The tiny profile adapting to ``targets``, evaluating and training mono on the first (unscaled)."""
    data = yaml.safe_load(TINY.read_text())
    data["targets"] = targets
    data["evaluate"]["targets"] = [split_options(targets[0])[0]]
    data["mono"]["dataset"] = split_options(targets[0])[0]
    for name, values in sections.items():
        data[name].update(values)
    return parse_params(data)


def test_scale_auto_parses_and_only_targets_may_say_it() -> None:
    assert split_options("pairs:cam?scale=auto") == ("pairs:cam", SpecOptions(scale=None))
    params = _params(["pairs:cam?scale=auto"], evaluate={"targets": ["pairs:cam"]})
    assert params.targets == ["pairs:cam?scale=auto"]
    with pytest.raises(ConfigError, match=r"scale=auto is chosen for params\.yaml.s targets only"):
        _params(["pairs:cam"], evaluate={"targets": ["pairs:cam?scale=auto"]})


def test_scale_auto_is_chosen_once_kept_in_the_manifest_and_read_by_every_stage(camera: Path) -> None:
    cam, drop = f"pairs:{camera / 'cam'}", camera / "ingested"
    drop.mkdir()
    (drop / ".gitkeep").touch()  # as a fresh clone has it: a target with no pairs, not an error
    params = _params([f"{cam}?scale=auto", f"pairs:{drop}?scale=auto"])
    calls = []

    def counted(spec, pairs, max_disp):
        calls.append(spec)
        return auto_scale(spec, pairs, max_disp)

    data_root = camera / "data"
    write_manifests(params, data_root, "targets", auto_scale=functools.partial(counted, max_disp=MAX_DISP))
    assert calls == [cam]  # once, for the target with pairs
    chosen = read_auto_scale(manifest_path(spec_name(cam), data_root, "targets"))
    pairs = dataset_pairs(cam, data_root=data_root)  # the pairs at scale 1, as target_manifests measured them
    assert chosen == suggested_scale(estimate_disparity_range(pairs).disparity_px, MAX_DISP) < 1
    assert estimate_disparity_range(pairs).disparity_px * chosen <= 0.9 * MAX_DISP
    by_spec = target_pairs_by_spec(params, data_root)
    assert [p.scale for p in by_spec[f"{cam}?scale=auto"]] == [chosen, chosen]
    assert by_spec[f"pairs:{drop}?scale=auto"] == []
    assert target_scales(by_spec) == {f"{cam}?scale=auto": {"n_pairs": 2, "scale": chosen},
                                      f"pairs:{drop}?scale=auto": {"n_pairs": 0, "scale": None}}
    # an explicit scale of the same manifest is the spec's, whatever auto chose
    assert {p.scale for p in dataset_pairs(f"{cam}?scale=0.5", data_root=data_root)} == {0.5}


def test_a_folder_with_no_pairs_is_still_an_error_outside_the_targets(camera: Path) -> None:
    empty = camera / "empty"
    empty.mkdir(exist_ok=True)
    params = _params([f"pairs:{camera / 'cam'}"], mono={"dataset": f"pairs:{empty}"})
    with pytest.raises(DatasetError, match="is empty"):
        write_manifests(params, camera / "data2", "targets", auto_scale=None)


def test_a_stage_refuses_a_scale_below_the_network_in_one_line_naming_the_smallest(camera: Path) -> None:
    cam = f"pairs:{camera / 'cam'}"
    write_manifests(_params([cam]), camera / "data3", "targets")
    with pytest.raises(DatasetError) as error:
        dataset_pairs(f"{cam}?scale=0.25", data_root=camera / "data3")  # 96 px high → 24 px
    message = str(error.value)
    assert "\n" not in message and message.startswith(f"{cam}?scale=0.25: the 192x96 image"), message
    assert "would be 48x24 px, below the network's smallest input of 32 px a side" in message
    assert message.endswith("the smallest scale for it is 0.3334")
