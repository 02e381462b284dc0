"""The pixel limit: an image over it is refused from its header, before any pixel is decoded."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from ucfnet.data import formats
from ucfnet.data.specs import scan_dataset
from ucfnet.errors import ConfigError
from ucfnet.io.pixel_limit import (
    DEFAULT_MAX_PIXELS,
    ImageTooLargeError,
    UnboundedImageError,
    header_size,
    max_pixels,
    set_max_pixels,
)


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
    too_large = r"bomb\.png: 8000x8000 = 64\.0 MP exceeds the pixel limit of 16\.0 MP"
    with pytest.raises(ImageTooLargeError, match=too_large):
        formats.read_image(bomb)
    with pytest.raises(ImageTooLargeError):
        formats.image_size(bomb)


def test_the_limit_is_a_setting_and_an_image_at_it_passes(tmp_path):
    image = _png(tmp_path / "a.png", 20, 30)
    set_max_pixels(600)
    assert max_pixels() == 600 and formats.read_image(image).shape == (20, 30, 3)
    set_max_pixels(599)
    with pytest.raises(ImageTooLargeError, match=r"a\.png: 30x20"):
        formats.read_image(image)
    for bad in (0, -5, 2.5, True):
        with pytest.raises(ConfigError, match="max_pixels"):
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


def _never_decoded(monkeypatch) -> None:
    def no_decoding(*args, **kwargs):
        raise AssertionError("the image was decoded before its size was bounded")

    monkeypatch.setattr(formats.cv2, "imread", no_decoding)


def test_a_5000x5000_pam_named_png_is_refused_from_its_header(tmp_path, monkeypatch):
    # Pillow cannot parse PAM (P7); OpenCV decodes it whatever the name says.
    pam = tmp_path / "big.png"
    header = b"P7\nWIDTH 5000\nHEIGHT 5000\nDEPTH 1\nMAXVAL 255\nTUPLTYPE GRAYSCALE\nENDHDR\n"
    with open(pam, "wb") as handle:
        handle.write(header)
        handle.truncate(len(header) + 5000 * 5000)  # a real, complete (sparse) PAM file
    assert header_size(pam) is None
    _never_decoded(monkeypatch)
    with pytest.raises(ImageTooLargeError, match=r"big\.png: 5000x5000 = 25\.0 MP exceeds the pixel limit"):
        formats.read_image(pam)
    with pytest.raises(ImageTooLargeError, match=r"big\.png"):
        formats.image_size(pam)


def test_a_small_pam_within_the_limit_is_read(tmp_path):
    pam = tmp_path / "small.pam"
    cv2.imwrite(str(pam), np.full((3, 5), 255, np.uint8))
    assert formats.read_image(pam).shape == (3, 5, 3)


def test_a_radiance_hdr_named_png_is_refused_before_decoding(tmp_path, monkeypatch):
    hdr = tmp_path / "scene.hdr"
    cv2.imwrite(str(hdr), np.ones((40, 60, 3), np.float32))
    disguised = tmp_path / "scene.png"
    hdr.rename(disguised)
    _never_decoded(monkeypatch)
    for read in (formats.read_image, formats.image_size, formats.read_occlusion_mask):
        with pytest.raises(UnboundedImageError, match=r"scene\.png: .*no header read gives its size") as error:
            read(disguised)
        assert "\n" not in str(error.value)


def test_a_kitti_disparity_bomb_is_refused_from_its_header(tmp_path, monkeypatch):
    bomb = tmp_path / "disp.png"
    cv2.imwrite(str(bomb), np.zeros((8000, 8000), np.uint16))
    _never_decoded(monkeypatch)
    with pytest.raises(ImageTooLargeError, match=r"disp\.png: 8000x8000"):
        formats.read_disparity(bomb)
