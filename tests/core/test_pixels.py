"""Any decoded image as the 2-D grey frame the core measures: colour, Bayer mosaics, depths."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from dropwatch.pixels import BAYER_PATTERNS, FrameError, to_luminance

H, W = 48, 64


def scene_bgr(dtype=np.uint8) -> np.ndarray:
    """A smooth colour scene (gradients in each channel), BGR as OpenCV holds it."""
    top = 255 if dtype == np.uint8 else 4095  # a 12-bit camera in a 16-bit container
    v, u = np.mgrid[0:H, 0:W]
    b = top * (0.2 + 0.6 * u / W)
    g = top * (0.3 + 0.5 * v / H)
    r = top * (0.9 - 0.5 * (u + v) / (W + H))
    return np.dstack([b, g, r]).round().astype(dtype)


def mosaic(bgr: np.ndarray, pattern: str) -> np.ndarray:
    """The raw sensor image of ``bgr`` through a colour filter array named by its first row's
    first two pixels (RG: R G / G B)."""
    index = {"B": 0, "G": 1, "R": 2}
    cells = {"RG": "RGGB", "BG": "BGGR", "GB": "GBRG", "GR": "GRBG"}[pattern]
    out = np.zeros(bgr.shape[:2], bgr.dtype)
    for k, colour in enumerate(cells):
        dy, dx = divmod(k, 2)
        out[dy::2, dx::2] = bgr[dy::2, dx::2, index[colour]]
    return out


def test_equal_channels_give_exactly_the_grey_in_8_and_16_bits():
    for dtype, top in ((np.uint8, 255), (np.uint16, 65535)):
        grey = (np.arange(H * W).reshape(H, W) * (top // (H * W))).astype(dtype)
        for channels in (3, 4):
            out = to_luminance(np.dstack([grey] * channels), "test")
            assert out.dtype == dtype and np.array_equal(out, grey), (dtype, channels)


def test_colour_becomes_bt601_luminance_or_one_channel():
    bgr = np.zeros((H, W, 3), np.uint8)
    bgr[:] = (30, 120, 210)
    assert int(to_luminance(bgr, "t")[3, 3]) == round(0.114 * 30 + 0.587 * 120 + 0.299 * 210)
    for channel, value in (("blue", 30), ("green", 120), ("red", 210)):
        out = to_luminance(bgr, "t", channel=channel)
        assert out.shape == (H, W) and out.flags.c_contiguous and int(out[0, 0]) == value


def test_16_bit_and_12_bit_values_are_never_scaled():
    twelve = (np.arange(H * W).reshape(H, W) % 4096).astype(np.uint16)
    out = to_luminance(twelve, "t")
    assert out.dtype == np.uint16 and np.array_equal(out, twelve)
    assert out is not twelve  # a new array: the backend may reuse its buffer
    bgr = scene_bgr(np.uint16)
    colour = to_luminance(bgr, "t")
    b, g, r = (bgr[..., k].astype(float) for k in range(3))
    assert colour.dtype == np.uint16  # 12-bit levels, not squeezed to 0–255
    assert np.abs(colour - (0.114 * b + 0.587 * g + 0.299 * r)).max() <= 1


@pytest.mark.parametrize("pattern", BAYER_PATTERNS)
@pytest.mark.parametrize("dtype", [np.uint8, np.uint16])
def test_a_bayer_mosaic_is_demosaiced_to_the_scenes_luminance(pattern, dtype):
    bgr = scene_bgr(dtype)
    truth = cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY).astype(float)
    out = to_luminance(mosaic(bgr, pattern), "cam", bayer=pattern)
    assert out.dtype == dtype and out.shape == (H, W)
    inner = (slice(2, -2), slice(2, -2))
    top = 255 if dtype == np.uint8 else 4095
    assert np.abs(out[inner] - truth[inner]).max() <= 0.02 * top, pattern
    # the wrong pattern swaps red and blue: measurably not the scene
    wrong = {"RG": "BG", "BG": "RG", "GB": "GR", "GR": "GB"}[pattern]
    other = to_luminance(mosaic(bgr, pattern), "cam", bayer=wrong)
    assert np.abs(other[inner] - truth[inner]).max() > 0.05 * top


@pytest.mark.parametrize("raw, expected", [
    (np.zeros((H, W), np.float32), "float32 pixels; frames must be 8- or 16-bit"),
    (np.zeros((2, H, W, 3), np.uint8), "shape (2, 48, 64, 3)"),
    (np.zeros((H, W, 2), np.uint8), "shape (48, 64, 2)"),
    (np.zeros((0, W), np.uint8), "empty image"),
    ([[1, 2], [3, 4]], "not an array"),
])
def test_anything_else_is_a_frame_error_naming_where(raw, expected):
    with pytest.raises(FrameError) as info:
        to_luminance(raw, "camera 0 frame 7")
    message = str(info.value)
    assert message.startswith("camera 0 frame 7: ") and expected in message
    assert "\n" not in message


def test_a_bayer_pattern_needs_one_channel_and_a_known_name():
    with pytest.raises(FrameError, match="cam: a Bayer mosaic has one channel"):
        to_luminance(scene_bgr(), "cam", bayer="RG")
    with pytest.raises(FrameError, match="cam: Bayer pattern 'RB' is not one of RG, BG, GB, GR"):
        to_luminance(np.zeros((H, W), np.uint8), "cam", bayer="RB")
