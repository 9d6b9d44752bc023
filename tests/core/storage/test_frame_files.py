"""Frame files as a recording holds them: colour, 16-bit, raw mosaics, and files cut short or
corrupt, all real files written by OpenCV."""

from __future__ import annotations

import logging

import cv2
import numpy as np
import pytest

from dropwatch.storage.datasets import FrameError, load_dataset, read_image, write_dataset
from dropwatch.types import Polarity, ViewRect

H, W = 48, 64


def grey_scene(dtype=np.uint8) -> np.ndarray:
    v, u = np.mgrid[0:H, 0:W]
    top = 200 if dtype == np.uint8 else 4000
    return (top * (0.2 + 0.4 * u / W + 0.3 * v / H)).round().astype(dtype)


def colour_scene() -> np.ndarray:
    v, u = np.mgrid[0:H, 0:W]
    return np.dstack([40 + 2 * u, 60 + 3 * v, 220 - u - v]).astype(np.uint8)


def write(path, image, params=()) -> None:
    assert cv2.imwrite(str(path), image, list(params)), path


def refused(path) -> str:
    with pytest.raises(FrameError) as info:
        read_image(path)
    message = str(info.value)
    assert str(path) in message and "\n" not in message
    return message


@pytest.mark.parametrize("ext", ["png", "tiff", "bmp"])
def test_a_colour_file_with_equal_channels_reads_as_the_same_grey(tmp_path, ext):
    grey = grey_scene()
    write(tmp_path / f"g.{ext}", grey)
    write(tmp_path / f"c.{ext}", cv2.cvtColor(grey, cv2.COLOR_GRAY2BGR))
    assert np.array_equal(read_image(tmp_path / f"c.{ext}"), read_image(tmp_path / f"g.{ext}"))
    assert np.array_equal(read_image(tmp_path / f"c.{ext}"), grey)


def test_a_colour_jpeg_with_equal_channels_reads_as_the_grey_jpeg(tmp_path):
    grey = grey_scene()
    quality = (cv2.IMWRITE_JPEG_QUALITY, 100)
    write(tmp_path / "g.jpg", grey, quality)
    write(tmp_path / "c.jpg", cv2.cvtColor(grey, cv2.COLOR_GRAY2BGR), quality)
    g, c = read_image(tmp_path / "g.jpg"), read_image(tmp_path / "c.jpg")
    assert c.ndim == 2 and c.dtype == np.uint8
    # JPEG codes colour as YCbCr: equal channels have no chroma, so the luma is the grey
    assert np.abs(c.astype(int) - g.astype(int)).max() <= 1
    assert np.abs(c.astype(int) - grey.astype(int)).max() <= 2


@pytest.mark.parametrize("ext", ["png", "tiff", "bmp"])
def test_a_coloured_file_reads_as_its_bt601_luminance_and_says_so_once(tmp_path, ext, caplog):
    bgr = colour_scene()
    for i in range(3):
        write(tmp_path / f"{i}.{ext}", bgr)
    with caplog.at_level(logging.INFO, logger="dropwatch.storage"):
        images = [read_image(tmp_path / f"{i}.{ext}") for i in range(3)]
    b, g, r = (bgr[..., k].astype(float) for k in range(3))
    expected = 0.114 * b + 0.587 * g + 0.299 * r
    for image in images:
        assert image.shape == (H, W) and not image.flags.writeable
        assert np.abs(image - expected).max() <= 1
    notes = [rec.getMessage() for rec in caplog.records if "luminance" in rec.getMessage()]
    assert len(notes) == 1 and str(tmp_path) in notes[0]


def test_a_coloured_jpeg_reads_as_its_luminance(tmp_path):
    bgr = colour_scene()
    write(tmp_path / "c.jpg", bgr, (cv2.IMWRITE_JPEG_QUALITY, 100))
    image = read_image(tmp_path / "c.jpg")
    expected = cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY).astype(int)
    assert image.ndim == 2 and np.abs(image.astype(int) - expected).max() <= 3


@pytest.mark.parametrize("ext", ["png", "tiff"])
def test_16_bit_and_12_bit_files_keep_their_dtype_and_values(tmp_path, ext):
    twelve = (np.arange(H * W).reshape(H, W) % 4096).astype(np.uint16)
    full = (np.arange(H * W).reshape(H, W) * 21).astype(np.uint16)
    for name, image in (("twelve", twelve), ("full", full)):
        write(tmp_path / f"{name}.{ext}", image)
        back = read_image(tmp_path / f"{name}.{ext}")
        assert back.dtype == np.uint16 and np.array_equal(back, image), name
    colour = np.dstack([twelve] * 3)
    write(tmp_path / f"colour.{ext}", colour)
    back = read_image(tmp_path / f"colour.{ext}")
    assert back.dtype == np.uint16 and np.array_equal(back, twelve)


def test_a_dataset_that_declares_its_bayer_pattern_is_demosaiced(tmp_path):
    grey = grey_scene(np.uint16)
    write(tmp_path / "raw.png", grey)  # a grey scene: every filter sees the same level
    views = (ViewRect("real", 0, 0, 32, 48), ViewRect("mirror", 32, 0, 32, 48))
    write_dataset(tmp_path, [], polarity=Polarity.DARK, views=views)
    spec = (tmp_path / "dataset.yaml").read_text() + "bayer: RG\n"
    (tmp_path / "dataset.yaml").write_text(spec)
    (tmp_path / "manifest.csv").write_text("image,x_um,y_um,z_um,delay_us\nraw.png,,,,400\n")
    ds = load_dataset(tmp_path)
    assert ds.spec.bayer == "RG"
    image = read_image(ds.image_path(ds.rows[0]), bayer=ds.spec.bayer)
    assert image.dtype == np.uint16 and np.abs(image[2:-2, 2:-2].astype(int)
                                                - grey[2:-2, 2:-2]).max() <= 2


def test_a_truncated_jpeg_is_refused_not_measured_as_whole(tmp_path):
    write(tmp_path / "whole.jpg", colour_scene())
    data = (tmp_path / "whole.jpg").read_bytes()
    (tmp_path / "cut.jpg").write_bytes(data[: len(data) * 2 // 3])
    assert "truncated JPEG: no end-of-image marker (FFD9)" in refused(tmp_path / "cut.jpg")
    (tmp_path / "padded.jpg").write_bytes(data + b"\x00" * 16)  # trailing padding is fine
    assert read_image(tmp_path / "padded.jpg").shape == (H, W)


def test_a_truncated_png_is_refused(tmp_path):
    write(tmp_path / "whole.png", grey_scene())
    data = (tmp_path / "whole.png").read_bytes()
    (tmp_path / "cut.png").write_bytes(data[:-20])
    assert "truncated PNG" in refused(tmp_path / "cut.png")


@pytest.mark.parametrize("compression", [1, 5])  # none, LZW
def test_a_truncated_tiff_is_refused(tmp_path, compression):
    write(tmp_path / "whole.tiff", grey_scene(np.uint16),
          (cv2.IMWRITE_TIFF_COMPRESSION, compression))
    data = (tmp_path / "whole.tiff").read_bytes()
    assert read_image(tmp_path / "whole.tiff").dtype == np.uint16
    (tmp_path / "cut.tiff").write_bytes(data[: len(data) // 2])
    assert "truncated TIFF" in refused(tmp_path / "cut.tiff")
    (tmp_path / "stub.tiff").write_bytes(data[:6])
    assert "truncated TIFF" in refused(tmp_path / "stub.tiff")


def test_a_tiff_with_a_broken_directory_is_refused_as_corrupt(tmp_path):
    write(tmp_path / "whole.tiff", grey_scene())
    data = bytearray((tmp_path / "whole.tiff").read_bytes())
    data[4:8] = (len(data) + 100).to_bytes(4, "little")  # first directory past the end
    (tmp_path / "lost.tiff").write_bytes(bytes(data))
    assert "TIFF" in refused(tmp_path / "lost.tiff")


def test_garbage_bytes_are_named_as_no_frame_format(tmp_path):
    (tmp_path / "noise.png").write_bytes(np.random.default_rng(1).bytes(5000))
    message = refused(tmp_path / "noise.png")
    assert "corrupt image (not a PNG, JPEG, TIFF or BMP file: it starts with b'" in message
