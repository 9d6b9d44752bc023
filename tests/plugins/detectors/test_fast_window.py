"""The compiled window kernel of the ``fast`` detector on drawn frames, where the answer is
known exactly: blobs are 8-connected however they are shaped, a second droplet or a satellite is
told from noise, and the centroid of a flat disk is its centre."""

from __future__ import annotations

import numpy as np
import pytest

from dropwatch.types import DetectStatus, Polarity, ViewRect
from dropwatch_plugins.detectors.fast import FastDetector, FastDetectorSettings

GROUND, INK = 200, 60  # a backlit droplet is dark on a bright ground


def frame(*shapes) -> np.ndarray:
    """A 200×200 uint8 frame of even ground with the boolean masks ``shapes`` drawn dark."""
    img = np.full((200, 200), GROUND, np.uint8)
    for mask in shapes:
        img[mask] = INK
    return img


def disk(cx: float, cy: float, r: float) -> np.ndarray:
    yy, xx = np.mgrid[:200, :200]
    return (xx - cx) ** 2 + (yy - cy) ** 2 <= r * r


def detect(img: np.ndarray, window=(60, 60, 80, 80), **settings):
    det = FastDetector(FastDetectorSettings(**settings))
    (res,) = det.detect(img, [ViewRect("real", *window)], Polarity.DARK)
    return res


def test_a_flat_disk_is_found_at_its_centre():
    res = detect(frame(disk(99.3, 101.6, 12.0)))
    assert res.status is DetectStatus.OK
    # a flat (unblurred) disk on an even ground: the weighted centroid is the pixel set's
    assert abs(res.u_px - 99.3) < 0.05 and abs(res.v_px - 101.6) < 0.05
    assert abs(res.diameter_px - 24.0) < 0.5


def test_a_u_shaped_blob_is_one_blob_not_two():
    """Two rows of runs meeting only at the bottom (a U): joined by the run below them, one
    8-connected blob — the droplet — with no satellite."""
    u = np.zeros((200, 200), bool)
    u[80:110, 85:92] = True  # left arm
    u[80:110, 108:115] = True  # right arm
    u[110:118, 85:115] = True  # the bottom joining them
    res = detect(frame(u), min_diameter_px=10)
    assert res.status is DetectStatus.OK, res
    assert res.satellites == 0
    ys, xs = np.nonzero(u)
    assert abs(res.u_px - xs.mean()) < 0.05 and abs(res.v_px - ys.mean()) < 0.05


def test_diagonal_neighbours_join_a_blob():
    d = disk(100, 100, 10)
    assert d[93, 107] and not d[92, 107] and not d[93, 108]
    d[92, 108] = d[91, 109] = True  # a spur touching the disk's rim (107, 93) only at a corner
    res = detect(frame(d))
    assert res.status is DetectStatus.OK and res.satellites == 0


def test_a_satellite_is_counted_and_left_out_of_the_centroid():
    res = detect(frame(disk(100, 110, 11), disk(100, 75, 3)))
    assert res.status is DetectStatus.OK
    assert res.satellites == 1
    assert abs(res.u_px - 100) < 0.05 and abs(res.v_px - 110) < 0.05  # the satellite's pull: none


def test_two_droplets_in_a_window_are_several():
    res = detect(frame(disk(80, 100, 10), disk(120, 100, 10)))
    assert res.status is DetectStatus.SEVERAL
    assert "2 droplet-sized blobs" in res.message


def test_a_droplet_cut_by_the_window_is_edge():
    res = detect(frame(disk(65, 100, 10)))
    assert res.status is DetectStatus.EDGE
    assert "border" in res.message


def test_specks_of_noise_are_neither_satellites_nor_blobs_that_move_the_centroid():
    """Noise pixels just above the cut but far below the minimum contrast, scattered over the
    window: the droplet is found where it is and no satellite is reported."""
    rng = np.random.default_rng(3)
    img = frame(disk(100, 100, 11))
    ys, xs = rng.integers(61, 139, 40), rng.integers(61, 139, 40)
    far = (xs - 100) ** 2 + (ys - 100) ** 2 > 16 ** 2
    img[ys[far], xs[far]] = GROUND - 17  # above the cut (~14 levels) but not a satellite's peak
    res = detect(img, min_contrast_grey8=20.0)
    assert res.status is DetectStatus.OK and res.satellites == 0
    assert abs(res.u_px - 100) < 0.1 and abs(res.v_px - 100) < 0.1


@pytest.mark.parametrize("dtype, scale", [(np.uint8, 1), (np.uint16, 257)])
def test_bright_droplets_and_16_bit_frames(dtype, scale):
    img = np.full((200, 200), 40 * scale, dtype)
    img[disk(101.5, 98.5, 12)] = 180 * scale
    det = FastDetector()
    (res,) = det.detect(img, [ViewRect("real", 60, 60, 80, 80)], Polarity.BRIGHT)
    assert res.status is DetectStatus.OK
    assert abs(res.u_px - 101.5) < 0.05 and abs(res.v_px - 98.5) < 0.05


def test_two_windows_in_one_call_give_what_one_at_a_time_gives():
    img = frame(disk(50, 60, 11), disk(150, 140, 9))
    windows = (ViewRect("real", 20, 30, 60, 60), ViewRect("mirror", 120, 110, 60, 60))
    one = [FastDetector().detect(img, [w], Polarity.DARK)[0] for w in windows]
    det = FastDetector()
    det.detect(img, windows, Polarity.DARK)  # the first call learns the windows…
    both = det.detect(img, windows, Polarity.DARK)  # …the second takes them in one call
    assert det._pairs[id(windows)][0] is windows
    assert both == one
