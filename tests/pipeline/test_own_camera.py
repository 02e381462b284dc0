"""docs/own-camera.md as a test: camera pairs whose disparities exceed the network's range, seen at a
scale that fits, through `ucfnet infer --dataset` and `ucfnet evaluate`; the same pairs at scale 1
are refused with the range check's message. And issue 46's new camera: pairs dropped into data/inbox
are ingested and adapted to by one round of the pipeline, at the scale ?scale=auto chooses.

The camera: Middlebury-layout pairs of 160x320 with disparities of 25-60 px (``middlebury:DIR``,
ground truth and calib.txt beside them) and the same images as ``pairs:DIR`` (left/ and right/), for
a network of max_disp 32 (the tiny profile's), so scale 1 is refused and 0.45 fits.
"""

from __future__ import annotations

import json
import re
import shutil
import sys
from pathlib import Path

import pytest
import torch
import yaml
from test_pipeline_dvc import ROOT, TINY, _project_files, ran_stages, run

from ucfnet.cli import main
from ucfnet.data.formats import read_kitti_disparity, read_pfm
from ucfnet.data.synthetic import generate_synthetic_domain
from ucfnet.io.checkpoints import save_checkpoint
from ucfnet.models.area.network import AreaUncertaintyNet
from ucfnet.models.stereo.network import UCFNet

MAX_DISP = 32
SIZE = (160, 320)
SCALE = 0.45


def _camera(root: Path) -> tuple[Path, Path]:
    """``root/mb`` (Middlebury layout) and ``root/cam`` (``pairs:`` layout) holding the same 3 pairs."""
    scenes = generate_synthetic_domain(root / "mb", "target", 3, *SIZE, max_disparity=60.0, min_disparity=25.0,
                                       seed=11)
    for side, name in (("left", "im0.png"), ("right", "im1.png")):
        (root / "cam" / side).mkdir(parents=True)
        for index, scene in enumerate(scenes):
            shutil.copy2(scene / name, root / "cam" / side / f"frame{index:03d}.png")
    return root / "mb", root / "cam"


@pytest.fixture(scope="module")
def camera(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    return _camera(tmp_path_factory.mktemp("camera"))


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory: pytest.TempPathFactory) -> Path:
    torch.manual_seed(0)
    stereo = UCFNet(max_disp=MAX_DISP, width=0.125)
    area = AreaUncertaintyNet(width=0.125, disparity_scale=float(MAX_DISP))
    return save_checkpoint(tmp_path_factory.mktemp("ckpt") / "model.pt", stereo=stereo, area=area)


def _refused(code: int, capsys: pytest.CaptureFixture[str]) -> str:
    error = capsys.readouterr().err
    assert code == 2 and error.count("\n") == 1, error
    assert "max_disp = 32" in error and "at scale 1" in error, error
    return error


def test_scale_one_is_refused_naming_the_scale_that_fits(camera, checkpoint: Path, tmp_path: Path, capsys) -> None:
    mb, cam = camera
    error = _refused(main(["infer", "--checkpoint", str(checkpoint), "--dataset", f"pairs:{cam}",
                           "--out", str(tmp_path / "maps"), "--device", "cpu"]), capsys)
    fit = float(re.search(rf"pairs:{re.escape(str(cam))}\?scale=([0-9.]+)", error).group(1))
    assert SCALE <= fit <= 0.55  # the test runs at 0.45, a little below the suggestion
    assert not (tmp_path / "maps").exists() or not any((tmp_path / "maps").iterdir())
    _refused(main(["evaluate", "--checkpoint", str(checkpoint), "--dataset", f"middlebury:{mb}", "--device", "cpu"]),
             capsys)
    left, right = cam / "left" / "frame000.png", cam / "right" / "frame000.png"
    error = _refused(main(["infer", "--checkpoint", str(checkpoint), str(left), str(right),
                           "--out", str(tmp_path / "one"), "--device", "cpu"]), capsys)
    assert "--scale 0." in error


def test_at_a_fitting_scale_maps_come_back_at_the_camera_resolution(camera, checkpoint: Path, tmp_path: Path,
                                                                    capsys) -> None:
    mb, cam = camera
    out = tmp_path / "maps"
    assert main(["infer", "--checkpoint", str(checkpoint), "--dataset", f"pairs:{cam}?scale={SCALE}",
                 "--out", str(out), "--device", "cpu"]) == 0
    record = json.loads((out / "infer.json").read_text())
    assert record["pairs_written"] == 3
    for entry in record["pair_folders"]:
        folder = out / entry["folder"]
        for name in ("disparity.pfm", "uncertainty_pixel.pfm", "uncertainty_area.pfm"):
            assert read_pfm(folder / name).shape == SIZE, name
        assert json.loads((folder / "infer.json").read_text())["scale"] == SCALE
    # a rerun at the same scale skips every pair; another scale redoes them
    assert main(["infer", "--checkpoint", str(checkpoint), "--dataset", f"pairs:{cam}?scale={SCALE}",
                 "--out", str(out), "--device", "cpu"]) == 0
    assert "0 pairs written, 3 skipped" in capsys.readouterr().out
    one = tmp_path / "one"
    assert main(["infer", "--checkpoint", str(checkpoint), str(cam / "left" / "frame000.png"),
                 str(cam / "right" / "frame000.png"), "--scale", str(SCALE), "--out", str(one), "--device", "cpu"]) == 0
    assert read_pfm(one / "disparity.pfm").shape == SIZE
    report = tmp_path / "metrics.json"
    assert main(["evaluate", "--checkpoint", str(checkpoint), "--dataset", f"middlebury:{mb}?scale={SCALE}",
                 "--json", str(report), "--device", "cpu"]) == 0
    metrics = json.loads(report.read_text())
    assert metrics["n_pairs"] == 3 and 0 <= metrics["bad2"] <= 100


#: the new camera of issue 46: four pairs whose disparities reach about 1.35 x max_disp at scale 1
NEW_CAMERA_PAIRS, NEW_CAMERA_REACH = 4, 1.35 * MAX_DISP


@pytest.mark.slow
def test_pairs_dropped_in_the_inbox_are_ingested_and_adapted_to_with_no_edit(tmp_path: Path) -> None:
    """A new camera's pairs (disparities up to 1.35 x max_disp) dropped into data/inbox: the ingest
    moves them to data/ingested, and `dvc repro` of the tiny profile as it is (its targets hold
    pairs:data/ingested?scale=auto) adapts to them at the scale auto chose (below 1, recorded in
    predict.json); every pair is predicted and labelled in round 1, and round 1's model writes the
    camera's uncertainty maps at its own resolution. The same pairs at scale 1 are refused."""
    project = tmp_path / "repo"
    for name in _project_files():
        target = project / name
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(ROOT / name, target)
    shutil.copy2(TINY, project / "params.yaml")  # the tiny profile as it is: its targets hold the ingested pairs
    scenes = generate_synthetic_domain(tmp_path / "camera", "target", NEW_CAMERA_PAIRS, *SIZE,
                                       max_disparity=NEW_CAMERA_REACH, min_disparity=12.0, seed=11)
    for side, name in (("left", "im0.png"), ("right", "im1.png")):
        (project / "data" / "inbox" / side).mkdir(parents=True)
        for index, scene in enumerate(scenes):
            shutil.copy2(scene / name, project / "data" / "inbox" / side / f"frame{index:03d}.png")
    run(["git", "init", "-q"], project)
    run(["git", "add", "-A"], project)
    run(["git", "commit", "-qm", "tiny profile, camera pairs in the inbox"], project)
    ingest = run([sys.executable, "-c", (
        "from ucfnet.ingest.paths import IngestPaths; from ucfnet.ingest.run import ingest_inbox;"
        "print(len(ingest_inbox(IngestPaths.under('.'), min_age_seconds=0).accepted))")], project)
    assert ingest.stdout.split()[-1] == str(NEW_CAMERA_PAIRS)
    result = run(["dvc", "repro", "adapt@r1"], project)
    assert {"target_manifests", "predict@r1", "filter@r1", "adapt@r1"} <= ran_stages(result.stdout)
    recorded = json.loads((project / "metrics/rounds/r1/predict.json").read_text())["targets"]
    chosen = recorded["pairs:data/ingested?scale=auto"]
    assert chosen["n_pairs"] == NEW_CAMERA_PAIRS and 0.4 <= chosen["scale"] < MAX_DISP / NEW_CAMERA_REACH, recorded
    report = (project / "docs/report/report.md")
    assert not report.exists() or "data/ingested" in report.read_text()
    listed = run([sys.executable, "-c", (
        "import json; from pathlib import Path; from ucfnet.data.specs import scan_dataset;"
        "from ucfnet.pseudo_labels.store import read_label_table;"
        "from ucfnet.inference.store import read_prediction_table;"
        "t = read_label_table('runs/rounds/r1/labels/labels.parquet');"
        "paths = dict(zip(t['pair_id'], t['label_path']));"
        "predicted = set(read_prediction_table('runs/rounds/r1/predictions')['pair_id']);"
        "ids = [p.pair_id for p in scan_dataset('pairs:data/ingested', Path('data')).pairs];"
        "print(json.dumps([paths[i] for i in ids if i in predicted]))")],
        project).stdout
    label_paths = json.loads(listed)
    assert len(label_paths) == NEW_CAMERA_PAIRS  # every camera pair predicted and labelled in round 1
    for name in label_paths:  # labels are stored at the camera's resolution
        assert read_kitti_disparity(project / "runs/rounds/r1/labels" / name).shape == SIZE
    maps = run([sys.executable, "-m", "ucfnet.cli", "infer", "--checkpoint", "runs/rounds/r1/model.pt",
                "--dataset", f"pairs:data/ingested?scale={chosen['scale']:g}", "--out", "maps", "--device", "cpu"],
               project)
    assert f"{NEW_CAMERA_PAIRS} pairs written" in maps.stdout
    record = json.loads((project / "maps" / "infer.json").read_text())
    for entry in record["pair_folders"]:
        assert read_pfm(project / "maps" / entry["folder"] / "uncertainty_area.pfm").shape == SIZE
    params = yaml.safe_load((project / "params.yaml").read_text())
    params["targets"] = [t.replace("pairs:data/ingested?scale=auto", "pairs:data/ingested") for t in params["targets"]]
    (project / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    refused = run(["dvc", "repro", "predict@r1"], project, check=False)
    output = refused.stdout + refused.stderr
    assert refused.returncode != 0 and "'pairs:data/ingested'" in output and "max_disp = 32" in output, output
    assert "pairs:data/ingested?scale=0." in output
