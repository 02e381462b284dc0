"""Checkpoints carry a SHA-256 of their whole payload (configs, metadata, tensors): same-size corruption
anywhere is refused in one line, old files still load."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
import torch

from ucfnet.errors import CheckpointError
from ucfnet.io.checkpoints import (
    CHECKSUM_KEY,
    TENSOR_CHECKSUM_KEY,
    load_checkpoint,
    payload_checksum,
    save_checkpoint,
    tensor_checksum,
)
from ucfnet.models.stereo.network import UCFNet


def _saved(tmp_path: Path) -> tuple[Path, UCFNet]:
    torch.manual_seed(0)
    stereo = UCFNet(max_disp=32, width=0.125)
    return save_checkpoint(tmp_path / "model.pt", stereo=stereo, meta={"stage": "test"}), stereo


def _largest_tensor_bytes(stereo: UCFNet) -> bytes:
    tensor = max(stereo.state_dict().values(), key=lambda t: t.numel())
    return tensor.detach().cpu().contiguous().numpy().tobytes()


def test_bytes_flipped_inside_a_tensor_with_the_mtime_restored_are_refused(tmp_path: Path) -> None:
    path, stereo = _saved(tmp_path)
    load_checkpoint(path)  # intact: loads
    data = bytearray(path.read_bytes())
    start = bytes(data).find(_largest_tensor_bytes(stereo))
    assert start > 0
    stat = path.stat()
    for offset in range(start + 100, start + 108):
        data[offset] ^= 0xFF
    path.write_bytes(bytes(data))
    os.utime(path, ns=(stat.st_atime_ns, stat.st_mtime_ns))  # what `dvc status` looks at is unchanged
    assert path.stat().st_size == stat.st_size and path.stat().st_mtime_ns == stat.st_mtime_ns
    with pytest.raises(CheckpointError, match=r"model\.pt is corrupt: its contents .* do not match the SHA") as error:
        load_checkpoint(path)
    assert "\n" not in str(error.value)


def test_a_byte_flipped_in_the_config_is_refused(tmp_path: Path) -> None:
    """The pickled config: max_disp 32 becomes 48 with one byte, a network that would build and load."""
    path, _ = _saved(tmp_path)
    data = bytearray(path.read_bytes())
    value = data.index(b"K", data.index(b"max_disp")) + 1  # BININT1's operand: the int itself
    assert data[value] == 32
    data[value] = 48
    path.write_bytes(bytes(data))
    assert torch.load(path, weights_only=True)["stereo"]["config"]["max_disp"] == 48  # still a valid file
    with pytest.raises(CheckpointError, match=r"model\.pt is corrupt: its contents") as error:
        load_checkpoint(path)
    assert "\n" not in str(error.value)


def test_metadata_is_covered_and_older_tensor_digests_are_still_checked(tmp_path: Path) -> None:
    path, _ = _saved(tmp_path)
    payload = torch.load(path, map_location="cpu", weights_only=True)
    assert payload[CHECKSUM_KEY] == payload_checksum(payload)
    assert payload_checksum({**payload, "meta": {"stage": "tset"}}) != payload[CHECKSUM_KEY]
    assert payload_checksum({**payload, "meta": {"stage": "test", "step": None}}) != payload[CHECKSUM_KEY]
    legacy = {key: value for key, value in payload.items() if key != CHECKSUM_KEY}
    legacy[TENSOR_CHECKSUM_KEY] = tensor_checksum(legacy)
    state = legacy["stereo"]["state"]
    name = max(state, key=lambda key: state[key].numel())
    state[name] = state[name].clone()
    state[name].view(-1)[0] += 1.0
    with open(path, "wb") as handle:
        torch.save(legacy, handle)
    with pytest.raises(CheckpointError, match="corrupt: its tensors do not match"):
        load_checkpoint(path)


def test_a_checkpoint_from_before_the_checksum_still_loads(tmp_path: Path) -> None:
    path, stereo = _saved(tmp_path)
    payload = torch.load(path, map_location="cpu", weights_only=True)
    del payload[CHECKSUM_KEY]
    with open(path, "wb") as handle:
        torch.save(payload, handle)
    loaded = load_checkpoint(path)
    for key, value in stereo.state_dict().items():
        assert torch.equal(loaded.stereo.state_dict()[key], value)


def test_the_checksum_covers_the_training_state_and_is_reproducible(tmp_path: Path) -> None:
    torch.manual_seed(0)
    stereo = UCFNet(max_disp=32, width=0.125)
    training = {"global_step": 3, "rng": [torch.arange(4), torch.zeros(0)], "flags": torch.ones(2, dtype=torch.bool)}
    first = save_checkpoint(tmp_path / "a.pt", stereo=stereo, training=training)
    second = save_checkpoint(tmp_path / "b.pt", stereo=stereo, training=training)
    digest = torch.load(first, weights_only=True)[CHECKSUM_KEY]
    assert digest == torch.load(second, weights_only=True)[CHECKSUM_KEY] and len(digest) == 64
    changed = save_checkpoint(tmp_path / "c.pt", stereo=stereo, training={**training, "rng": [torch.arange(5)]})
    assert torch.load(changed, weights_only=True)[CHECKSUM_KEY] != digest


def test_a_checkpoint_of_another_width_is_refused_in_one_short_line(tmp_path: Path) -> None:
    path, _ = _saved(tmp_path)
    payload = torch.load(path, map_location="cpu", weights_only=True)
    payload["stereo"]["config"]["width"] = 0.25  # the weights are of width 0.125
    payload[CHECKSUM_KEY] = payload_checksum(payload)  # saved so, not corrupted
    with open(path, "wb") as handle:
        torch.save(payload, handle)
    with pytest.raises(CheckpointError) as error:
        load_checkpoint(path)
    message = str(error.value)
    assert "\n" not in message and len(message) < 600, message
    assert "model.pt" in message and "width=0.25" in message and "another shape" in message


class _Payload:
    """Any pickled Python object: a weights-only load refuses it."""


def test_a_file_of_pickled_objects_is_not_a_checkpoint_and_no_unsafe_advice_reaches_the_user(tmp_path: Path) -> None:
    path = tmp_path / "evil.pt"
    torch.save({"format": "ucfnet-checkpoint", "object": _Payload()}, path)
    with pytest.raises(CheckpointError) as error:
        load_checkpoint(path)
    message = str(error.value)
    assert "evil.pt is not a ucfnet checkpoint" in message and "\n" not in message
    assert "weights_only=False" not in message and "likely succeed" not in message


def test_a_full_disk_while_saving_is_one_clear_error_and_keeps_the_previous_file(tmp_path: Path) -> None:
    import subprocess

    disk = tmp_path / "disk"
    disk.mkdir()
    if os.geteuid() != 0 or subprocess.run(["mount", "-t", "tmpfs", "-o", "size=64k", "tmpfs", str(disk)],
                                           capture_output=True).returncode != 0:
        pytest.skip("cannot mount a tmpfs here")
    try:
        previous = disk / "model.pt"
        previous.write_bytes(b"the previous checkpoint")
        with pytest.raises(CheckpointError, match=r"model\.pt could not be written \(.*MiB free") as error:
            save_checkpoint(previous, stereo=UCFNet(max_disp=32, width=0.125))
        assert "\n" not in str(error.value)
        assert previous.read_bytes() == b"the previous checkpoint" and sorted(os.listdir(disk)) == ["model.pt"]
    finally:
        subprocess.run(["umount", str(disk)], check=True)
