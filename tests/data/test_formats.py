"""Readers and writers of ucfnet.data.formats: round trips, hand-made files, and bad input."""

from __future__ import annotations

import struct

import cv2
import numpy as np
import pytest

from ucfnet.data.formats import (
    Calibration,
    image_size,
    read_calib,
    read_disparity,
    read_image,
    read_kitti_disparity,
    read_occlusion_mask,
    read_pfm,
    write_calib,
    write_image,
    write_kitti_disparity,
    write_occlusion_mask,
    write_pfm,
)
from ucfnet.errors import InputFileError


@pytest.mark.parametrize("little_endian", [True, False])
@pytest.mark.parametrize("channels", [1, 3])
def test_pfm_round_trip_both_byte_orders(tmp_path, little_endian, channels):
    rng = np.random.default_rng(0)
    shape = (5, 7) if channels == 1 else (5, 7, 3)
    array = rng.normal(size=shape).astype(np.float32)
    array[0, 0] = np.inf
    path = tmp_path / "x.pfm"
    write_pfm(path, array, little_endian=little_endian)
    header = path.read_bytes().split(b"\n")[2]
    assert float(header) == (-1.0 if little_endian else 1.0)
    np.testing.assert_array_equal(read_pfm(path), array)


def test_pfm_hand_made_big_endian_is_bottom_up(tmp_path):
    # 2x3 single-channel, big-endian (positive scale); rows stored bottom row first.
    bottom, top = [1.0, 2.0, 3.0], [4.0, 5.0, float("inf")]
    raw = b"Pf\n3 2\n1.0\n" + struct.pack(">6f", *bottom, *top)
    path = tmp_path / "hand.pfm"
    path.write_bytes(raw)
    array = read_pfm(path)
    assert array.dtype == np.float32 and array.shape == (2, 3)
    np.testing.assert_array_equal(array[0], np.array(top, np.float32))
    np.testing.assert_array_equal(array[1], np.array(bottom, np.float32))
    disparity = read_disparity(path)
    assert disparity[0, 2] == 0.0 and disparity[1, 0] == 1.0


def test_pfm_little_endian_hand_made(tmp_path):
    path = tmp_path / "le.pfm"
    path.write_bytes(b"Pf\n2 1\n-1.0\n" + struct.pack("<2f", 7.5, 0.25))
    np.testing.assert_array_equal(read_pfm(path), [[7.5, 0.25]])


@pytest.mark.parametrize("content, message", [
    (b"P6\n2 2\n255\n" + bytes(12), "bad PFM header"),
    (b"Pf\n2 2\n-1.0\n" + bytes(8), "truncated PFM"),
    (b"Pf\nabc 2\n-1.0\n" + bytes(16), "bad PFM header"),
])
def test_pfm_bad_files_name_the_file(tmp_path, content, message):
    path = tmp_path / "bad.pfm"
    path.write_bytes(content)
    with pytest.raises(InputFileError, match=message) as info:
        read_pfm(path)
    assert str(path) in str(info.value)


def test_missing_files_raise_input_file_error(tmp_path):
    for reader in (read_pfm, read_kitti_disparity, read_image, read_calib, read_disparity):
        with pytest.raises(InputFileError, match="not found"):
            reader(tmp_path / "missing.pfm" if reader is read_disparity else tmp_path / "missing")


def test_kitti_hand_made_png(tmp_path):
    raw = np.array([[0, 256, 512], [65535, 1, 25600]], dtype=np.uint16)
    path = tmp_path / "000000_10.png"
    cv2.imwrite(str(path), raw)
    disparity = read_kitti_disparity(path)
    assert disparity.dtype == np.float32
    np.testing.assert_allclose(disparity, raw / 256.0)
    np.testing.assert_allclose(read_disparity(path), raw / 256.0)


def test_kitti_round_trip_keeps_invalid_zero(tmp_path):
    disparity = np.array([[0.0, 1.5, np.inf], [np.nan, -2.0, 200.123], [1e-4, 255.99, 3.0]], np.float32)
    path = tmp_path / "d.png"
    write_kitti_disparity(path, disparity)
    assert cv2.imread(str(path), cv2.IMREAD_UNCHANGED).dtype == np.uint16
    back = read_kitti_disparity(path)
    assert back[0, 0] == 0 and back[0, 2] == 0 and back[1, 0] == 0 and back[1, 1] == 0
    assert back[2, 0] > 0  # a tiny valid disparity is not turned into "invalid"
    np.testing.assert_allclose(back[1, 2], 200.123, atol=1 / 256)
    np.testing.assert_allclose(back[2, 1], 255.99, atol=1 / 256)


def test_kitti_wrong_bit_depth_is_an_error(tmp_path):
    path = tmp_path / "eight_bit.png"
    cv2.imwrite(str(path), np.full((4, 4), 7, np.uint8))
    with pytest.raises(InputFileError, match="16-bit") as info:
        read_kitti_disparity(path)
    assert str(path) in str(info.value)


MIDDLEBURY_CALIB = """cam0=[3979.911 0 1244.772; 0 3979.911 1019.507; 0 0 1]
cam1=[3979.911 0 1369.115; 0 3979.911 1019.507; 0 0 1]
doffs=124.343
baseline=193.001
width=2964
height=1988
ndisp=270
isint=0
vmin=23
vmax=245
dyavg=0
dymax=0
"""


def test_read_middlebury_calib(tmp_path):
    path = tmp_path / "calib.txt"
    path.write_text(MIDDLEBURY_CALIB)
    calib = read_calib(path)
    assert calib.focal == pytest.approx(3979.911)
    assert calib.baseline == pytest.approx(193.001)
    assert calib.doffs == pytest.approx(124.343)
    assert (calib.width, calib.height, calib.ndisp) == (2964, 1988, 270)
    assert (calib.vmin, calib.vmax) == (23.0, 245.0)
    # Middlebury depth (mm) = f · B / (d + doffs)
    assert calib.depth(np.array([100.0]))[0] == pytest.approx(3979.911 * 193.001 / 224.343, rel=1e-5)
    assert calib.depth(np.array([0.0]))[0] == 0


def test_calib_round_trip_and_eth3d_style(tmp_path):
    calib = Calibration(focal=384.0, baseline=100.0, doffs=0.0, width=384, height=192, ndisp=64,
                        vmin=1.5, vmax=60.25, cx=191.5, cy=95.5)
    write_calib(tmp_path / "calib.txt", calib)
    assert read_calib(tmp_path / "calib.txt") == calib
    # ETH3D files have no ndisp/vmin/vmax lines.
    (tmp_path / "eth.txt").write_text("cam0=[541.8 0 553.4; 0 541.8 232.5; 0 0 1]\n"
                                      "cam1=[541.8 0 553.4; 0 541.8 232.5; 0 0 1]\ndoffs=0\n"
                                      "baseline=59.9\nwidth=941\nheight=490\n")
    eth = read_calib(tmp_path / "eth.txt")
    assert eth.ndisp is None and eth.vmax is None and eth.baseline == pytest.approx(59.9)


@pytest.mark.parametrize("text", [
    "baseline=1\n", "cam0=[1 0; 0 1]\nbaseline=3\n", "cam0=[a 0 0; 0 1 0; 0 0 1]\nbaseline=1",
])
def test_bad_calib_is_an_error(tmp_path, text):
    path = tmp_path / "calib.txt"
    path.write_text(text)
    with pytest.raises(InputFileError, match="calib"):
        read_calib(path)


def test_images_8_and_16_bit_gray_and_colour(tmp_path):
    rgb = np.zeros((3, 4, 3), np.uint8)
    rgb[..., 0] = 255  # pure red
    cv2.imwrite(str(tmp_path / "c8.png"), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    image = read_image(tmp_path / "c8.png")
    assert image.dtype == np.float32 and image.shape == (3, 4, 3)
    np.testing.assert_allclose(image[0, 0], [1, 0, 0])

    bgr16 = np.zeros((3, 4, 3), np.uint16)
    bgr16[..., 0] = 65535  # blue in OpenCV's BGR order
    cv2.imwrite(str(tmp_path / "c16.png"), bgr16)
    np.testing.assert_allclose(read_image(tmp_path / "c16.png")[1, 1], [0, 0, 1])

    gray16 = np.full((3, 4), 32768, np.uint16)
    cv2.imwrite(str(tmp_path / "g16.png"), gray16)
    gray = read_image(tmp_path / "g16.png")
    assert gray.shape == (3, 4, 3)
    np.testing.assert_allclose(gray, 32768 / 65535, rtol=1e-6)

    cv2.imwrite(str(tmp_path / "g8.png"), np.arange(12, dtype=np.uint8).reshape(3, 4))
    gray8 = read_image(tmp_path / "g8.png")
    np.testing.assert_array_equal(gray8[..., 0], gray8[..., 2])
    assert gray8[2, 3, 1] == pytest.approx(11 / 255)

    rgba = np.zeros((3, 4, 4), np.uint8)
    rgba[..., 1], rgba[..., 3] = 200, 10
    cv2.imwrite(str(tmp_path / "a.png"), rgba)
    np.testing.assert_allclose(read_image(tmp_path / "a.png")[0, 0], [0, 200 / 255, 0], rtol=1e-6)
    assert image_size(tmp_path / "a.png") == (3, 4)


def test_write_image_round_trip(tmp_path):
    image = np.random.default_rng(1).uniform(size=(6, 5, 3)).astype(np.float32)
    write_image(tmp_path / "x.png", image)
    np.testing.assert_allclose(read_image(tmp_path / "x.png"), image, atol=0.5 / 255 + 1e-6)


def test_corrupt_image_names_the_file(tmp_path):
    path = tmp_path / "broken.png"
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + b"garbage" * 10)
    with pytest.raises(InputFileError, match="corrupt") as info:
        read_image(path)
    assert str(path) in str(info.value)


def test_read_disparity_dispatch_and_invalid_conventions(tmp_path):
    disparity = np.array([[np.inf, 2.0], [-np.inf, 3.5]], np.float32)
    write_pfm(tmp_path / "d.pfm", disparity)
    np.testing.assert_array_equal(read_disparity(tmp_path / "d.pfm"), [[0, 2.0], [0, 3.5]])
    write_pfm(tmp_path / "colour.pfm", np.zeros((2, 2, 3), np.float32))
    with pytest.raises(InputFileError, match="single-channel"):
        read_disparity(tmp_path / "colour.pfm")
    (tmp_path / "d.exr").write_bytes(b"x")
    with pytest.raises(InputFileError, match=r"\.pfm, \.png or \.npy"):
        read_disparity(tmp_path / "d.exr")


def test_read_disparity_takes_a_2d_float_npy_and_never_unpickles(tmp_path):
    np.save(tmp_path / "d.npy", np.array([[np.inf, 2.0], [-1.0, 3.5]], np.float64))
    disparity = read_disparity(tmp_path / "d.npy")
    assert disparity.dtype == np.float32
    np.testing.assert_array_equal(disparity, [[0, 2.0], [0, 3.5]])
    np.save(tmp_path / "image.npy", np.zeros((2, 2, 3), np.float32))
    with pytest.raises(InputFileError, match=r"image\.npy: float32 array of shape \(2, 2, 3\)"):
        read_disparity(tmp_path / "image.npy")
    np.save(tmp_path / "objects.npy", np.array([{"a": 1}], dtype=object), allow_pickle=True)
    with pytest.raises(InputFileError, match=r"objects\.npy: unreadable \.npy file"):
        read_disparity(tmp_path / "objects.npy")


def test_nan_in_a_disparity_is_an_error_naming_the_file(tmp_path):
    path = tmp_path / "nan.pfm"
    write_pfm(path, np.array([[1.0, np.nan]], np.float32))
    with pytest.raises(InputFileError, match="NaN") as info:
        read_disparity(path)
    assert str(path) in str(info.value)


def test_occlusion_mask_round_trip(tmp_path):
    nonoccluded = np.array([[True, False], [False, True]])
    valid = np.array([[True, True], [False, True]])
    write_occlusion_mask(tmp_path / "m.png", nonoccluded, valid)
    raw = cv2.imread(str(tmp_path / "m.png"), cv2.IMREAD_UNCHANGED)
    np.testing.assert_array_equal(raw, [[255, 128], [0, 255]])
    np.testing.assert_array_equal(read_occlusion_mask(tmp_path / "m.png"), nonoccluded)
