"""Frame files checked before they are decoded (issue 15 item 4): the size, channels and depth a
header declares against DROPWATCH_MAX_FRAME_MB, so a small file that declares a huge image costs
its header, not its decoding. cv2.imread is replaced by a tripwire wherever the file must not be
decoded."""

from __future__ import annotations

import struct

import cv2
import numpy as np
import pytest

from dropwatch.storage.datasets import FrameError, read_image
from dropwatch.storage.frame_files import MAX_FRAME_MB_ENV
from dropwatch.storage.frame_headers import inspect

from image_bombs import declaring_png

H, W = 40, 50


@pytest.fixture
def no_decoding(monkeypatch):
    def tripwire(*args, **kwargs):
        raise AssertionError("the file was decoded")
    monkeypatch.setattr(cv2, "imread", tripwire)


@pytest.fixture(autouse=True)
def default_limit(monkeypatch):
    monkeypatch.delenv(MAX_FRAME_MB_ENV, raising=False)


def refused(path) -> str:
    with pytest.raises(FrameError) as info:
        read_image(path)
    message = str(info.value)
    assert message.startswith(f"{path}: ") and "\n" not in message
    return message


def test_a_png_declaring_16000_square_16_bit_rgba_is_refused_before_decoding(tmp_path,
                                                                              no_decoding):
    declaring_png(tmp_path / "bomb.png", 16000, 16000, 16, 6)
    assert refused(tmp_path / "bomb.png") == (
        f"{tmp_path / 'bomb.png'}: PNG declares 16000×16000 px, 4 channels of 16 bits: 2048 MB "
        "decoded, over the 256 MB limit (DROPWATCH_MAX_FRAME_MB); not decoded")


def test_a_png_declaring_20000_square_8_bit_grey_is_refused_before_decoding(tmp_path,
                                                                             no_decoding):
    declaring_png(tmp_path / "big.png", 20000, 20000, 8, 0)
    assert "PNG declares 20000×20000 px, 1 channel of 8 bits: 400 MB decoded, over the 256 MB" \
        in refused(tmp_path / "big.png")


def colour(dtype=np.uint8) -> np.ndarray:
    v, u = np.mgrid[0:H, 0:W]
    return np.dstack([u * 4, v * 5, 255 - u - v]).astype(dtype)


@pytest.mark.parametrize("ext,image", [
    ("png", colour()), ("png", colour(np.uint16)), ("png", colour()[..., 0]),
    ("tiff", colour(np.uint16)), ("tiff", np.dstack([colour(), colour()[..., :1]])),
    ("jpg", colour()), ("jpg", colour()[..., 0]), ("bmp", colour()),
    ("bmp", np.dstack([colour(), colour()[..., :1]]))])
def test_the_limit_is_the_decoded_size_the_header_declares(tmp_path, monkeypatch, ext, image):
    """Just under the decoded size: refused undecoded; at it: decoded. So the header is read
    right for every format, depth and channel count a frame may have."""
    path = tmp_path / f"frame.{ext}"
    assert cv2.imwrite(str(path), image)
    decoded = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    with path.open("rb") as fh:
        assert inspect(fh, path.stat().st_size).decoded_bytes == decoded.nbytes
    monkeypatch.setenv(MAX_FRAME_MB_ENV, str(decoded.nbytes / 1e6))
    assert read_image(path).shape == (H, W)
    monkeypatch.setenv(MAX_FRAME_MB_ENV, str((decoded.nbytes - 1) / 1e6))
    monkeypatch.setattr(cv2, "imread", lambda *a: pytest.fail("decoded"))
    assert "MB decoded, over the" in refused(path)


def test_a_float_tiff_is_refused_from_its_header(tmp_path, no_decoding):
    path = tmp_path / "float.tiff"
    assert cv2.imwrite(str(path), np.zeros((H, W), np.float32))
    assert refused(path) == (f"{path}: corrupt image (32-bit floating-point samples; frames "
                             "must be 8- or 16-bit unsigned integers)")


@pytest.mark.parametrize("value", ["lots", "0", "-5", "nan", "inf"])
def test_a_limit_that_is_no_size_names_the_variable(tmp_path, monkeypatch, value):
    assert cv2.imwrite(str(tmp_path / "f.png"), colour())
    monkeypatch.setenv(MAX_FRAME_MB_ENV, value)
    assert refused(tmp_path / "f.png").endswith(
        f"DROPWATCH_MAX_FRAME_MB={value!r}: must be a number of megabytes > 0 (default 256)")


def test_an_opencv_exception_while_decoding_is_a_frame_error(tmp_path, monkeypatch):
    """OpenCV 5 raises cv2.error (its own size check, a decoder's assertion) where OpenCV 4
    returned None: one frame's error all the same, not an exception out of the reader."""
    assert cv2.imwrite(str(tmp_path / "f.png"), colour())

    def failing(*args):
        raise cv2.error("OpenCV(5.1.0) loadsave.cpp:80: error: (-215:Assertion failed) "
                        "pixels <= CV_IO_MAX_IMAGE_PIXELS in function 'validateInputImageSize'")
    monkeypatch.setattr(cv2, "imread", failing)
    message = refused(tmp_path / "f.png")
    assert "corrupt image (a PNG file OpenCV cannot decode: " in message
    assert "CV_IO_MAX_IMAGE_PIXELS" in message


@pytest.mark.parametrize("make,expected", [
    (lambda p: declaring_png(p, 0, 10, 8, 0), "corrupt PNG: declares 0×10 px"),
    (lambda p: declaring_png(p, 10, 10, 16, 3), "corrupt PNG: bit depth 16 with colour type 3"),
    (lambda p: p.write_bytes(b"BM" + bytes(12) + struct.pack("<IiiHHI", 40, 64, 64, 1, 24, 0)
                             + bytes(24)), "truncated BMP: image data runs to byte 12288"),
    (lambda p: p.write_bytes(b"\xff\xd8\xff\xda\x00\x02" + bytes(10) + b"\xff\xd9"),
     "corrupt JPEG: no frame header (SOF) before its image data"),
    (lambda p: p.write_bytes(b"GIF89a" + bytes(40)), "not a PNG, JPEG, TIFF or BMP file"),
    (lambda p: p.write_bytes(b"\xff\xd8" + b"\xff\xfe\x00\x02" * 5000 + b"\xff\xd9"),
     "no frame header (SOF) before its image data or in its first 1000 segments"),
])
def test_headers_that_declare_no_frame_are_refused_undecoded(tmp_path, no_decoding, make,
                                                             expected):
    path = tmp_path / "frame.img"
    make(path)
    assert expected in refused(path)
