"""docs/own-camera.md on a camera the default network cannot see at scale 1, measured end to end.

Generates ``--pairs`` synthetic pairs of 1110×1280 (rows × columns) with disparities of 40–210 px,
written twice: in the Middlebury layout (``middlebury:``, ground truth and ``calib.txt`` with
``ndisp`` beside them) and as a plain folder of pairs (``pairs:``). Then, with the shipped
pre-trained weights and the package's command lines only:

1. ``ucfnet infer --dataset SPEC`` at scale 1, for each layout: refused by the range check (the
   message, the estimated range and the suggested scale are recorded);
2. ``ucfnet infer --dataset SPEC?scale=S`` at the suggested scale: the maps' size and the run's
   pairs/s (``maps/infer.json``);
3. ``ucfnet evaluate --dataset middlebury:…?scale=S``: the pre-trained model's error on the camera;
4. with ``--round``: round 1 of the default pipeline on a clone of this repository whose params.yaml
   adds the camera's pairs (in ``data/ingested``, where the ingest flow puts them) as a target, as
   docs/own-camera.md step 4 says: first without a scale (``dvc repro predict@r1`` must fail with
   the range check's message), then at the scale (``dvc repro adapt@r1``); the adapted model is
   evaluated and inferred like the pre-trained one.

Everything is written under ``--work``; the figures go to ``--json`` (``metrics/camera_walkthrough.json``
is the committed one, shown in docs/own-camera.md by ``ucfnet results``). From the repository root::

    python scripts/camera_walkthrough.py --work /tmp/camera-walk --round --json metrics/camera_walkthrough.json

The round trains as the committed default does (``common.num_threads`` of params.yaml); ``--threads``
sets the CPU threads of every step (``OMP_NUM_THREADS`` for the command lines, ``common.num_threads``
in the clone), ``--cache`` shares a DVC cache.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from ucfnet.data.formats import read_pfm
from ucfnet.data.synthetic import generate_synthetic_domain
from ucfnet.io.jsonio import write_json

REPO = Path(__file__).resolve().parents[1]
#: the shipped weights: where the default's pre-training starts (params.yaml, their one home)
WEIGHTS = yaml.safe_load((REPO / "params.yaml").read_text())["pretrain"]["init_checkpoint"]
#: rows × columns of the camera, and its disparity range (px)
SIZE = (1110, 1280)
DISPARITIES = (40.0, 210.0)
SUGGESTED = re.compile(r"\?scale=(?P<scale>[0-9.]+) \(in params")
ESTIMATE = re.compile(r"disparities reach about (?P<px>[0-9.]+) px")


def _run(command: list[str], cwd: Path, check: bool = True) -> subprocess.CompletedProcess[str]:
    print("$", " ".join(command), flush=True)
    done = subprocess.run(command, cwd=cwd, capture_output=True, text=True)
    if check and done.returncode != 0:
        raise SystemExit(f"{' '.join(command)} failed ({done.returncode}):\n"
                         f"{done.stdout[-3000:]}\n{done.stderr[-3000:]}")
    return done


def _ucfnet(*args: str, cwd: Path = REPO, check: bool = True) -> subprocess.CompletedProcess[str]:
    return _run([sys.executable, "-m", "ucfnet.cli", *args], cwd, check)


def write_camera(work: Path, n_pairs: int, seed: int = 21) -> tuple[Path, Path]:
    """``work/mb`` (Middlebury layout) and ``work/cam`` (``pairs:`` layout) holding the same pairs."""
    scenes = generate_synthetic_domain(work / "mb", "target", n_pairs, *SIZE, max_disparity=DISPARITIES[1],
                                       min_disparity=DISPARITIES[0], seed=seed)
    for side, name in (("left", "im0.png"), ("right", "im1.png")):
        (work / "cam" / side).mkdir(parents=True, exist_ok=True)
        for index, scene in enumerate(scenes):
            shutil.copy2(scene / name, work / "cam" / side / f"frame{index:04d}.png")
    return work / "mb", work / "cam"


def _range(mb: Path) -> list[float]:
    """The smallest and largest ground-truth disparity over the camera's scenes (px)."""
    values = np.concatenate([read_pfm(scene / "disp0GT.pfm").ravel() for scene in sorted(mb.iterdir())])
    values = values[np.isfinite(values)]
    return [round(float(values.min()), 1), round(float(values.max()), 1)]


def refusal(spec: str, checkpoint: str, out: Path, cwd: Path = REPO) -> dict[str, Any]:
    """``ucfnet infer`` at scale 1: its exit code, its one-line message, the estimate and the suggestion."""
    done = _ucfnet("infer", "--checkpoint", checkpoint, "--dataset", spec, "--out", str(out), cwd=cwd, check=False)
    message = done.stderr.strip()
    suggested, estimate = SUGGESTED.search(message), ESTIMATE.search(message)
    if done.returncode != 2 or suggested is None or estimate is None:
        raise SystemExit(f"{spec} at scale 1 was not refused by the range check ({done.returncode}):\n{message}")
    return {"spec": spec, "exit_code": done.returncode, "message": message, "lines": message.count("\n") + 1,
            "estimated_px": float(estimate.group("px")), "suggested_scale": float(suggested.group("scale")),
            "wrote_nothing": not out.exists() or not any(out.iterdir())}


def maps(spec: str, checkpoint: str, out: Path, cwd: Path = REPO) -> dict[str, Any]:
    """``ucfnet infer --dataset`` into ``out``: the run record's pairs/s and the maps' size."""
    _ucfnet("infer", "--checkpoint", checkpoint, "--dataset", spec, "--out", str(out), cwd=cwd)
    record = json.loads((out / "infer.json").read_text())
    written = [path for entry in record["pair_folders"] for path in sorted((out / entry["folder"]).glob("*.pfm"))]
    return {"spec": spec, "pairs_written": record["pairs_written"], "pairs_per_second": record["pairs_per_second"],
            "maps": sorted({path.stem for path in written}),
            "map_shapes": [list(shape) for shape in sorted({read_pfm(path).shape for path in written})]}


def scores(spec: str, checkpoint: str, out: Path, cwd: Path = REPO) -> dict[str, Any]:
    """``ucfnet evaluate --dataset`` (ground truth scored at the camera's resolution)."""
    _ucfnet("evaluate", "--checkpoint", checkpoint, "--dataset", spec, "--json", str(out), cwd=cwd)
    values = json.loads(out.read_text())
    return {key: values[key] for key in ("n_pairs", "d1_all", "bad2", "epe") if key in values}


def pipeline_round(work: Path, cam: Path, mb: Path, scale: float, threads: int | None,
                   cache: Path | None) -> dict[str, Any]:
    """Round 1 of the default pipeline with the camera as a target, in a clone of this repository."""
    project = work / "project"
    _run(["git", "clone", "-q", str(REPO), str(project)], work)
    if cache is not None:
        _run([sys.executable, "-m", "dvc", "config", "--local", "cache.dir", str(cache)], project)
    for side in ("left", "right"):
        shutil.copytree(cam / side, project / "data" / "ingested" / side)
    params_path = project / "params.yaml"
    params = yaml.safe_load(params_path.read_text())
    if threads is not None:
        params["common"]["num_threads"] = threads
    base_targets = list(params["targets"])

    def use(spec: str) -> None:
        params["targets"] = [*base_targets, spec]
        params_path.write_text(yaml.safe_dump(params, sort_keys=False))

    use("pairs:data/ingested")
    refused = _run([sys.executable, "-m", "dvc", "repro", "predict@r1"], project, check=False)
    output = refused.stdout + refused.stderr
    message = next((line.strip() for line in output.splitlines() if "'pairs:data/ingested'" in line), "")
    if refused.returncode == 0 or "?scale=" not in message:
        raise SystemExit(f"predict@r1 was not refused at scale 1:\n{output[-3000:]}")
    spec = f"pairs:data/ingested?scale={scale:g}"
    use(spec)
    started = time.monotonic()
    adapted = _run([sys.executable, "-m", "dvc", "repro", "adapt@r1"], project)
    seconds = time.monotonic() - started
    ran = sorted(set(re.findall(r"Running stage '([^']+)'", adapted.stdout)))
    model = "runs/rounds/r1/model.pt"
    labels = json.loads((project / "metrics/rounds/r1/labels.json").read_text())
    return {"refused_at_scale_1": message, "target": spec, "stages_ran": ran, "adapt_seconds": round(seconds, 1),
            "labels": labels,
            "adapted_maps": maps(spec, model, work / "maps-adapted", cwd=project),
            "adapted_scores": scores(f"middlebury:{mb}?scale={scale:g}", model, work / "after.json", cwd=project)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--work", type=Path, required=True, help="an empty (or missing) folder for everything written")
    parser.add_argument("--pairs", type=int, default=4, help="camera pairs to generate (default: 4)")
    parser.add_argument("--round", action="store_true", help="also run round 1 of the default pipeline on them")
    parser.add_argument("--threads", type=int, default=None, help="common.num_threads of the round's clone")
    parser.add_argument("--cache", type=Path, default=None, help="a DVC cache folder for the round's clone")
    parser.add_argument("--json", type=Path, default=None, help="write the figures here")
    args = parser.parse_args()
    work = args.work.resolve()
    if work.exists() and any(work.iterdir()):
        raise SystemExit(f"--work {work}: not empty; give a new folder")
    work.mkdir(parents=True, exist_ok=True)
    if args.threads is not None:
        os.environ["OMP_NUM_THREADS"] = str(args.threads)  # the command lines' torch threads
    mb, cam = write_camera(work, args.pairs)
    checkpoint = str(REPO / WEIGHTS)
    record: dict[str, Any] = {
        "command": "python scripts/camera_walkthrough.py --work DIR" + (" --round" if args.round else ""),
        "camera": {"pairs": args.pairs, "rows": SIZE[0], "columns": SIZE[1], "ground_truth_px": _range(mb)},
        "checkpoint": WEIGHTS,
        "threads": args.threads or os.cpu_count(),
        "refused": {layout: refusal(f"{layout}:{folder}", checkpoint, work / f"refused-{layout}")
                    for layout, folder in (("pairs", cam), ("middlebury", mb))},
    }
    scale = min(entry["suggested_scale"] for entry in record["refused"].values())
    record["scale"] = scale
    record["pretrained_maps"] = {layout: maps(f"{layout}:{folder}?scale={scale:g}", checkpoint, work / f"maps-{layout}")
                                 for layout, folder in (("pairs", cam), ("middlebury", mb))}
    record["pretrained_scores"] = scores(f"middlebury:{mb}?scale={scale:g}", checkpoint, work / "before.json")
    if args.round:
        record["round"] = pipeline_round(work, cam, mb, scale, args.threads, args.cache)
    record = json.loads(json.dumps(record).replace(str(work), "DIR"))  # no machine's paths in the figures
    print(json.dumps(record, indent=2))
    if args.json is not None:
        write_json(args.json, record)
        print(f"written to {args.json}")


if __name__ == "__main__":
    main()
