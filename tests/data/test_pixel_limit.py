"""The pixel limit: an image over it is refused from its header, before any pixel is decoded."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from ucfnet.data import formats
from ucfnet.data.specs import scan_dataset
from ucfnet.io.pixel_limit import DEFAULT_MAX_PIXELS, ImageTooLargeError, header_size, max_pixels, set_max_pixels


@pytest.fixture(autouse=True)
def _restore_limit():
    yield
    set_max_pixels(DEFAULT_MAX_PIXELS)


def _png(path: Path, height: int, width: int) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), np.zeros((height, width, 3), np.uint8))
    return path


def test_a_small_file_that_decodes_to_8000x8000_is_refused_without_decoding(tmp_path, monkeypatch):
    bomb = tmp_path / "bomb.png"
    cv2.imwrite(str(bomb), np.zeros((8000, 8000), np.uint8))  # 64 MP, a few tens of KB on disk
    assert bomb.stat().st_size < 200_000 and header_size(bomb) == (8000, 8000)

    def no_decoding(*args, **kwargs):
        raise AssertionError("the image was decoded before its size was checked")

    monkeypatch.setattr(formats.cv2, "imread", no_decoding)
    with pytest.raises(ImageTooLargeError, match=r"bomb\.png: 8000x8000 = 64\.0 MP exceeds the pixel limit of 16\.0 MP"):
        formats.read_image(bomb)
    with pytest.raises(ImageTooLargeError):
        formats.image_size(bomb)


def test_the_limit_is_a_setting_and_an_image_at_it_passes(tmp_path):
    image = _png(tmp_path / "a.png", 20, 30)
    set_max_pixels(600)
    assert max_pixels() == 600 and formats.read_image(image).shape == (20, 30, 3)
    set_max_pixels(599)
    with pytest.raises(ImageTooLargeError, match="a.png: 30x20"):
        formats.read_image(image)
    for bad in (0, -5, 2.5, True):
        with pytest.raises(ValueError, match="max_pixels"):
            set_max_pixels(bad)


def test_an_unlabelled_pair_over_the_limit_is_rejected_with_the_reason(tmp_path):
    root = tmp_path / "drive"
    for name, (height, width) in {"ok.png": (16, 32), "big.png": (64, 128)}.items():
        _png(root / "left" / name, height, width)
        _png(root / "right" / name, height, width)
    set_max_pixels(16 * 32)
    result = scan_dataset(f"pairs:{root}", tmp_path)
    assert [p.left.name for p in result.pairs] == ["ok.png"]
    [rejected] = result.rejected
    assert rejected.path.name == "big.png" and "exceeds the pixel limit" in rejected.reason


def test_an_unparsable_header_is_left_to_the_decoder(tmp_path):
    broken = tmp_path / "broken.png"
    broken.write_bytes(b"not an image")
    assert header_size(broken) is None
    with pytest.raises(formats.InputFileError, match="corrupt"):
        formats.read_image(broken)
