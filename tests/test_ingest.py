"""Inbox ingest (the ucfnet.ingest package) without Prefect: validation, quarantine, idempotency, crash safety."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import time
from pathlib import Path
from types import ModuleType

import cv2
import numpy as np
import pytest

from ucfnet.data.pairs import pair_id_for
from ucfnet.data.specs import resolve_dataset
from ucfnet.ingest import commit, quarantine, run
from ucfnet.ingest.paths import IngestBusyError, IngestError, IngestPaths
from ucfnet.ingest.quarantine import LINK_NOTE_SUFFIX
from ucfnet.ingest.run import exclusive, ingest_inbox
from ucfnet.ingest.scan import name_problem
from ucfnet.ingest.tables import read_ingested, read_quarantined
from ucfnet.ingest.track import DVC_TRACKED, track_with_dvc

OLD = time.time() - 7200  # older than the orphan grace period


def _png(path: Path, seed: int, hw: tuple[int, int] = (32, 40)) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    image = np.random.default_rng(seed).integers(0, 255, (*hw, 3), dtype=np.uint8)
    assert cv2.imwrite(str(path), image)
    os.utime(path, (OLD, OLD), follow_symlinks=False)
    return path


def _pair(inbox: Path, name: str, seed: int, right_hw: tuple[int, int] = (32, 40)) -> tuple[Path, Path]:
    return _png(inbox / "left" / name, seed), _png(inbox / "right" / name, seed + 1000, right_hw)


def _old(path: Path) -> Path:
    os.utime(path, (OLD, OLD), follow_symlinks=False)
    return path


@pytest.fixture
def paths(tmp_path: Path) -> IngestPaths:
    return IngestPaths.under(tmp_path)


def _good_inbox(paths: IngestPaths, n: int = 3) -> dict[str, str]:
    """n good pairs; returns name → expected pair id."""
    expected = {}
    for k in range(n):
        left, right = _pair(paths.inbox, f"good{k}.png", seed=k)
        expected[f"good{k}.png"] = pair_id_for(left, right)
    return expected


def _inbox_files(paths: IngestPaths) -> list[str]:
    return sorted(p.relative_to(paths.inbox).as_posix() for p in paths.inbox.rglob("*") if not p.is_dir())


def test_name_rules() -> None:
    assert name_problem("scene_01.png") is None
    assert name_problem("IMG.JPG") is None
    for bad in ("", ".hidden.png", "a..b.png", "a\\b.png", "/etc/passwd", "x\n.png", "notes.txt"):
        assert name_problem(bad) is not None, bad


def test_accepts_good_and_quarantines_bad(paths: IngestPaths, tmp_path: Path) -> None:
    expected = _good_inbox(paths, 2)
    # corrupt left image
    (paths.inbox / "left").mkdir(parents=True, exist_ok=True)
    _old(_write(paths.inbox / "left" / "corrupt.png", b"not a png"))
    _png(paths.inbox / "right" / "corrupt.png", 50)
    _pair(paths.inbox, "mismatch.png", seed=60, right_hw=(32, 41))
    # same content as good0 under another name: a duplicate inside the batch
    for side in ("left", "right"):
        _old(_write(paths.inbox / side / "zcopy.png", (paths.inbox / side / "good0.png").read_bytes()))
    _pair(paths.inbox, "a..b.png", seed=70)
    _pair(paths.inbox, ".hidden.png", seed=80)
    outside = _png(tmp_path / "outside" / "secret.png", 90)
    (paths.inbox / "left" / "link.png").symlink_to(outside)
    _old(paths.inbox / "left" / "link.png")
    _png(paths.inbox / "right" / "link.png", 91)
    _png(paths.inbox / "left" / "orphan.png", 92)
    fresh = paths.inbox / "left" / "fresh.png"
    _png(fresh, 93)
    os.utime(fresh)  # just written: may still be uploading

    report = ingest_inbox(paths, min_age_seconds=60)

    assert sorted(p.pair_id for p in report.accepted) == sorted(expected.values())
    rows = read_ingested(paths)
    assert sorted(r["pair_id"] for r in rows) == sorted(expected.values())
    for row in rows:
        assert row["left"] == f"left/{row['pair_id']}.png" and (paths.target / row["left"]).is_file()
        assert (paths.target / row["right"]).is_file() and (row["height"], row["width"]) == (32, 40)
    reasons = {r["inbox_file"]: r["reason"] for r in read_quarantined(paths)}
    assert "corrupt" in reasons["left/corrupt.png"] and "left/corrupt.png" in reasons["left/corrupt.png"]
    assert "differs" in reasons["right/mismatch.png"]
    assert "duplicate" in reasons["left/zcopy.png"] and "duplicate" in reasons["right/zcopy.png"]
    assert "'..'" in reasons["left/a..b.png"] and "dot" in reasons["right/.hidden.png"]
    assert "symbolic link" in reasons["left/link.png"]
    assert "no right image" in reasons["left/orphan.png"]
    # the link is kept inert: a note naming its target, no live link to an outside file; the target
    # is never touched or copied
    assert not [p for p in paths.quarantine.rglob("*") if p.is_symlink()] and outside.is_file()
    [note] = (paths.quarantine / "left").glob(f"*{LINK_NOTE_SUFFIX}")
    assert str(outside) in note.read_text() and outside.read_bytes() not in note.read_bytes()
    # no quarantine file carries its inbox name
    assert not any(p.name in reasons for p in paths.quarantine.rglob("*.png"))
    assert _inbox_files(paths) == ["left/fresh.png"] and report.waiting == ["left/fresh.png"]
    assert not paths.work.exists() or not any(paths.work.rglob("*.png"))
    # the pipeline reads the folder as a pairs: dataset with the same ids
    pairs = resolve_dataset(f"pairs:{paths.target}", tmp_path)
    assert sorted(p.pair_id for p in pairs) == sorted(expected.values())


def _write(path: Path, data: bytes) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(data)
    return path


def test_idempotent_and_redropped_pair_is_duplicate(paths: IngestPaths) -> None:
    expected = _good_inbox(paths, 2)
    kept = {side: (paths.inbox / side / "good1.png").read_bytes() for side in ("left", "right")}
    first = ingest_inbox(paths, min_age_seconds=0)
    manifest_bytes = paths.manifest.read_bytes()
    second = ingest_inbox(paths, min_age_seconds=0)
    assert len(first.accepted) == 2 and not second.accepted and not second.quarantined
    assert paths.manifest.read_bytes() == manifest_bytes
    for side, data in kept.items():
        _old(_write(paths.inbox / side / "again.png", data))
    third = ingest_inbox(paths, min_age_seconds=0)
    assert not third.accepted
    assert all("duplicate" in q.reason and expected["good1.png"] in q.reason for q in third.quarantined)
    assert len(read_ingested(paths)) == 2


class CrashError(RuntimeError):
    pass


def _crash_after(monkeypatch: pytest.MonkeyPatch, module: ModuleType, name: str, calls_before_crash: int = 0) -> None:
    real = getattr(module, name)
    count = {"n": 0}

    def wrapper(*args, **kwargs):
        if count["n"] >= calls_before_crash:
            real(*args, **kwargs)
            raise CrashError(name)
        count["n"] += 1
        return real(*args, **kwargs)

    monkeypatch.setattr(module, name, wrapper)


@pytest.mark.parametrize(("module", "step", "calls"), [
    (commit, "write_journal", 0),        # journal written, nothing placed
    (commit, "_place", 1),               # crash after the second pair was placed
    (commit, "append_manifest", 0),      # placed and recorded, inbox untouched
    (commit, "_remove_from_inbox", 0),   # one pair's inbox files removed, the others left
    (quarantine, "write_rows", 0),       # quarantine table written, files not yet moved
])
def test_crash_then_rerun_loses_and_duplicates_nothing(
    paths: IngestPaths, monkeypatch: pytest.MonkeyPatch, module: ModuleType, step: str, calls: int,
) -> None:
    expected = _good_inbox(paths, 3)
    _pair(paths.inbox, "mismatch.png", seed=60, right_hw=(31, 40))
    with monkeypatch.context() as patch:
        _crash_after(patch, module, step, calls)
        with pytest.raises(CrashError):
            ingest_inbox(paths, min_age_seconds=0)
    ingest_inbox(paths, min_age_seconds=0)
    rows = read_ingested(paths)
    assert sorted(r["pair_id"] for r in rows) == sorted(expected.values())  # each exactly once
    assert sorted(p.name for p in (paths.target / "left").iterdir()) == sorted(f"{i}.png" for i in expected.values())
    assert _inbox_files(paths) == []
    quarantined = read_quarantined(paths)
    assert sorted(r["inbox_file"] for r in quarantined) == ["left/mismatch.png", "right/mismatch.png"]
    assert all("duplicate" not in r["reason"] for r in quarantined)
    assert len(list(paths.quarantine.glob("*/*.png"))) == 2
    assert not paths.journal.exists() and not paths.staging.exists()


def test_symlinked_inbox_folder_is_refused(paths: IngestPaths, tmp_path: Path) -> None:
    elsewhere = tmp_path / "elsewhere"
    _png(elsewhere / "a.png", 1)
    paths.inbox.mkdir(parents=True)
    (paths.inbox / "left").symlink_to(elsewhere)
    with pytest.raises(IngestError, match="link"):
        ingest_inbox(paths, min_age_seconds=0)
    assert (elsewhere / "a.png").is_file()


def test_unreadable_journal_is_a_clear_error(paths: IngestPaths) -> None:
    _write(paths.journal, b"{not json")
    with pytest.raises(IngestError, match="journal"):
        ingest_inbox(paths, min_age_seconds=0)


def test_file_replaced_after_scan_is_left_for_the_next_run(paths: IngestPaths, monkeypatch) -> None:
    _good_inbox(paths, 1)
    real_scan = run.scan_inbox

    def scan_then_replace(*args, **kwargs):
        scan = real_scan(*args, **kwargs)
        replaced = _png(paths.inbox / "left" / "good0.png", 999)  # rewritten by the uploader
        os.utime(replaced, (OLD + 5, OLD + 5))
        return scan

    monkeypatch.setattr(run, "scan_inbox", scan_then_replace)
    report = ingest_inbox(paths, min_age_seconds=0)
    assert not report.accepted and report.waiting == ["good0.png"]
    assert _inbox_files(paths) == ["left/good0.png", "right/good0.png"]


def test_a_second_concurrent_ingest_is_refused(paths: IngestPaths) -> None:
    _good_inbox(paths, 1)
    with exclusive(paths), pytest.raises(IngestBusyError, match="running"):
        ingest_inbox(paths, min_age_seconds=0)
    assert len(ingest_inbox(paths, min_age_seconds=0).accepted) == 1  # the lock is released


def test_a_pair_over_the_pixel_limit_is_quarantined_with_the_reason(paths: IngestPaths) -> None:
    from ucfnet.io.pixel_limit import DEFAULT_MAX_PIXELS, set_max_pixels

    _good_inbox(paths, 1)  # 32x40 pixels
    big = paths.inbox / "left" / "big.png"
    _old(_write(big, cv2.imencode(".png", np.zeros((8000, 8000), np.uint8))[1].tobytes()))  # 64 MP, tiny file
    _old(_write(paths.inbox / "right" / "big.png", big.read_bytes()))
    assert big.stat().st_size < 200_000
    set_max_pixels(DEFAULT_MAX_PIXELS)
    try:
        report = ingest_inbox(paths, min_age_seconds=0)
    finally:
        set_max_pixels(DEFAULT_MAX_PIXELS)
    assert len(report.accepted) == 1
    reasons = {q.inbox_file: q.reason for q in report.quarantined}
    assert sorted(reasons) == ["left/big.png", "right/big.png"]
    assert reasons and all("64.0 MP exceeds the pixel limit of 16.0 MP" in reason for reason in reasons.values())


REPO = Path(__file__).resolve().parents[1]


def _dvc_project(root: Path, gitignore: str) -> None:
    """A git + DVC project whose .gitignore is ``gitignore`` (the repository's shipped one)."""
    env = {**os.environ, "DVC_NO_ANALYTICS": "1"}
    subprocess.run(["git", "init", "-q"], cwd=root, check=True)
    subprocess.run([sys.executable, "-m", "dvc", "init", "-q"], cwd=root, check=True, env=env)
    (root / ".gitignore").write_text(gitignore)


def _git_ignored(root: Path, relative: str) -> bool:
    return subprocess.run(["git", "check-ignore", "-q", relative], cwd=root).returncode == 0


def test_the_shipped_gitignore_lets_dvc_track_the_ingested_pairs(tmp_path: Path) -> None:
    import functools

    _dvc_project(tmp_path, (REPO / ".gitignore").read_text())
    paths = IngestPaths.under(tmp_path)
    _good_inbox(paths, 2)
    report = ingest_inbox(paths, min_age_seconds=0, track=functools.partial(track_with_dvc, root=tmp_path))
    assert len(report.accepted) == 2 and _inbox_files(paths) == []
    for name in DVC_TRACKED:
        assert (paths.target / f"{name}.dvc").is_file()
        assert not _git_ignored(tmp_path, f"data/ingested/{name}.dvc")  # committable beside the data
        assert _git_ignored(tmp_path, f"data/ingested/{name}")  # the data itself stays out of git
    # and DVC itself finds them (its git-ignore check once skipped data/): a lost copy comes back
    # from a plain `dvc checkout`, as from a plain `dvc pull` in a clone
    kept = sorted(p.name for p in (paths.target / "left").iterdir())
    shutil.rmtree(paths.target / "left")
    subprocess.run([sys.executable, "-m", "dvc", "checkout", "-q"], cwd=tmp_path, check=True,
                   env={**os.environ, "DVC_NO_ANALYTICS": "1"})
    assert sorted(p.name for p in (paths.target / "left").iterdir()) == kept


def test_a_failed_dvc_add_is_an_error_with_dvcs_reason_and_keeps_the_inbox(tmp_path: Path) -> None:
    import functools

    # the .gitignore as it shipped before: every .dvc file in data/ingested is git-ignored
    shipped = (REPO / ".gitignore").read_text()
    _dvc_project(tmp_path, shipped.replace("!/data/ingested/*.dvc\n", ""))
    paths = IngestPaths.under(tmp_path)
    _good_inbox(paths, 2)
    track = functools.partial(track_with_dvc, root=tmp_path)
    with pytest.raises(IngestError, match="is git-ignored") as failure:
        ingest_inbox(paths, min_age_seconds=0, track=track)
    assert "dvc add data/ingested/left" in str(failure.value) and "\n" not in str(failure.value)
    assert len(_inbox_files(paths)) == 4  # nothing lost: the inbox copies stay
    assert len(read_ingested(paths)) == 2
    (tmp_path / ".gitignore").write_text(shipped)  # fixed: the next run finishes the batch
    report = ingest_inbox(paths, min_age_seconds=0, track=track)
    assert len(report.recovered) == 2 and _inbox_files(paths) == []
    assert (paths.target / "left.dvc").is_file() and not paths.journal.exists()


def test_the_report_gives_each_accepted_pair_its_row_offset(paths: IngestPaths) -> None:
    from skimage import data as skdata

    left, right, _ = skdata.stereo_motorcycle()
    bent = np.roll(right, 4, axis=0)  # rows 4 px off: not rectified
    for name, second in (("straight.png", right), ("bent.png", bent)):
        for side, image in (("left", left), ("right", second)):
            path = paths.inbox / side / name
            path.parent.mkdir(parents=True, exist_ok=True)
            assert cv2.imwrite(str(path), cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
            _old(path)
    report = ingest_inbox(paths, min_age_seconds=0)
    by_name = {pair.name: pair for pair in report.accepted}
    assert by_name["straight.png"].rectified and by_name["straight.png"].row_offset_px <= 0.5
    assert not by_name["bent.png"].rectified and abs(by_name["bent.png"].row_offset_px - 4) < 1


@pytest.mark.parametrize("hw", [(1, 1), (1, 320), (31, 320)])
def test_a_pair_with_a_side_below_32_px_is_quarantined_and_the_run_reports(paths: IngestPaths,
                                                                          hw: tuple[int, int]) -> None:
    _good_inbox(paths, 1)
    _pair(paths.inbox, "tiny.png", seed=70, right_hw=hw)
    _png(paths.inbox / "left" / "tiny.png", 71, hw=hw)
    report = ingest_inbox(paths, min_age_seconds=0)
    assert [pair.name for pair in report.accepted] == ["good0.png"]
    reasons = {q.inbox_file: q.reason for q in report.quarantined}
    assert sorted(reasons) == ["left/tiny.png", "right/tiny.png"]
    assert all(f"{hw[1]}x{hw[0]} px: a side below 32 px" in reason for reason in reasons.values()), reasons
    assert not list((paths.target / "left").glob("*tiny*"))
