"""The shard-mapped prediction flow on a local Dask cluster with a real tiny checkpoint."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from flows.predict_shards import ADDRESS_ENV, main, predict_shards_flow, shard, task_runner
from ucfnet.data.formats import write_image
from ucfnet.data.specs import resolve_dataset
from ucfnet.errors import ConfigError
from ucfnet.inference.store import read_prediction, read_prediction_table
from ucfnet.io.checkpoints import save_checkpoint
from ucfnet.models.stereo.network import UCFNet

MAX_DISP = 32


def _pairs_folder(root: Path, n: int, hw: tuple[int, int] = (32, 64)) -> Path:
    folder = root / "data" / "unlabelled"
    rng = np.random.default_rng(0)
    for k in range(n):
        for side in ("left", "right"):
            write_image(folder / side / f"img{k}.png", rng.random((*hw, 3), dtype=np.float32))
    return folder


def test_two_shards_on_a_local_dask_cluster(prefect_server, tmp_path: Path, monkeypatch) -> None:
    monkeypatch.delenv(ADDRESS_ENV, raising=False)
    _pairs_folder(tmp_path, 4)
    save_checkpoint(tmp_path / "model.pt", stereo=UCFNet(max_disp=MAX_DISP, width=0.125))
    result = predict_shards_flow(
        checkpoint="model.pt", dataset="pairs:data/unlabelled", out_dir="runs/pred", root=str(tmp_path),
        shard_size=2, n_workers=2, processes=False, device="cpu",
    )
    assert result["pairs"] == 4 and result["shards"] == 2
    store = tmp_path / "runs" / "pred"
    pairs = resolve_dataset(f"pairs:{tmp_path / 'data' / 'unlabelled'}", tmp_path / "data")
    table = read_prediction_table(store)
    assert list(table["pair_id"]) == [p.pair_id for p in pairs]  # every pair once, in order
    assert sorted(p.name for p in store.iterdir()) == sorted(
        ["predictions.parquet", *(f"{p.pair_id}.npz" for p in pairs)]
    )  # shard folders gone
    prediction = read_prediction(store / table["npz"][0])
    assert prediction.disparity.shape == (32, 64) and prediction.area is None
    assert table["area_mean"].isna().all()  # no area net: null survives the trip through the workers


def test_shards_and_runner_choice(monkeypatch) -> None:
    assert [len(s) for s in shard(list(range(5)), 2)] == [2, 2, 1]
    with pytest.raises(ConfigError):
        shard([1], 0)
    monkeypatch.setenv(ADDRESS_ENV, "tcp://10.1.2.3:8786")
    assert task_runner(n_workers=3).address == "tcp://10.1.2.3:8786"
    monkeypatch.delenv(ADDRESS_ENV)
    local = task_runner(n_workers=3)
    assert local.address is None and local.cluster_kwargs["n_workers"] == 3
    assert local.cluster_kwargs["threads_per_worker"] == 1


@pytest.mark.parametrize(("argv", "message"), [
    (["--checkpoint", "missing.pt", "--dataset", "pairs:data"], "argument --checkpoint: missing.pt: no such file"),
    (["--checkpoint", "model.pt", "--dataset", "nonsense"],
     "argument --dataset: dataset spec 'nonsense': expected KIND:DIR with KIND one of"),
    (["--checkpoint", "model.pt", "--dataset", "pairs:data", "--shard-size", "0"],
     "argument --shard-size: 0 is not above 0"),
])
def test_a_wrong_argument_is_one_error_line(tmp_path: Path, monkeypatch, capsys, argv: list[str],
                                            message: str) -> None:
    monkeypatch.chdir(tmp_path)
    (tmp_path / "model.pt").write_bytes(b"")  # argparse checks that it is there, not what it holds
    with pytest.raises(SystemExit) as ended:
        main(argv)
    assert ended.value.code == 2
    err = capsys.readouterr().err
    assert err.splitlines()[-1].partition(": error: ")[2].startswith(message), err
    assert "Traceback" not in err and not (tmp_path / "runs").exists()


def test_a_folder_without_pairs_is_one_error_line_before_any_server(tmp_path: Path, monkeypatch, capsys) -> None:
    monkeypatch.chdir(tmp_path)
    (tmp_path / "empty").mkdir()
    save_checkpoint(tmp_path / "model.pt", stereo=UCFNet(max_disp=MAX_DISP, width=0.125))
    with pytest.raises(SystemExit) as ended:
        main(["--checkpoint", "model.pt", "--dataset", "pairs:empty", "--workers", "1"])
    assert ended.value.code == 2
    err = capsys.readouterr().err
    assert err == ("predict_shards.py: error: dataset 'pairs:empty': folder empty is empty"
                   " (expected left/ and right/ folders of images matched by file name)\n"), err
    assert not (tmp_path / "runs").exists()
