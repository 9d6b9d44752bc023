"""The window kernel's runs pass sums a uint8 row of a droplet's window (up to ROW_F32_PX) in
float32, exactly (every partial sum a whole number below 2²⁴), and tells a single run from
the sums: the same runs, extents, satellite-high counts and weight sums as the float64 loop
that a uint16 frame of the same grey levels takes."""

from __future__ import annotations

import numpy as np
import pytest

from dropwatch_plugins.detectors import window_blobs as wb


def runs_of(image, dark, level, high):
    h, w = image.shape
    extremes = np.empty(h * (w // 2 + 1), np.int64)
    for y in range(h):
        extremes[y] = image[y].min() if dark else image[y].max()
    runs = np.zeros((h * (w // 2 + 1), wb.R_SIZE))
    n = wb.weight_runs(image, 0, 0, w, h, dark, level, high, extremes, runs)
    return runs[:n, :wb.R_BLOB]


@pytest.mark.parametrize("dark", [True, False], ids=["dark", "bright"])
@pytest.mark.parametrize("w", [9, 45, wb.ROW_F32_PX])
def test_uint8_rows_give_the_float64_loops_runs(dark, w):
    rng = np.random.default_rng(w)
    img = rng.normal(150.0, 3.0, (40, w))
    yy, xx = np.mgrid[:40, :w]
    for cx, cy, r in ((w / 2, 20.0, w / 4), (2.0, 8.0, 3.0), (w - 3.0, 30.0, 2.5)):
        img[(xx - cx) ** 2 + (yy - cy) ** 2 <= r * r] += -90.0 if dark else 90.0
    img[5, ::3] = 60 if dark else 240  # a row of many runs
    img = np.clip(np.round(img), 0, 255).astype(np.uint8)
    level = 120.5 if dark else 180.25
    for high in (5.0, 30.0, 30.5, -4.0):  # integral highs hit grey levels exactly
        got = runs_of(img, dark, level, high)
        want = runs_of(img.astype(np.uint16), dark, level, high)
        assert got.shape == want.shape and len(got) > 15
        np.testing.assert_array_equal(got[:, [wb.R_Y, wb.R_XA, wb.R_XB, wb.R_HI]],
                                      want[:, [wb.R_Y, wb.R_XA, wb.R_XB, wb.R_HI]])
        np.testing.assert_allclose(got[:, wb.R_S0:wb.R_S2 + 1], want[:, wb.R_S0:wb.R_S2 + 1],
                                   rtol=1e-12, atol=1e-9)


@pytest.mark.parametrize("level", [37.0, 37.4])  # a whole level hits grey levels exactly
def test_the_plans_runs_above_a_level_are_the_weighted_passs_runs(level):
    """The many-droplet plan's runs (the decimated contrast above its level, ends only) are
    exactly the runs the weighted pass finds at that level for the bright polarity: the
    same rows, the same first and last columns, rows of many runs and runs at both ends of
    a row included."""
    rng = np.random.default_rng(17)
    img = np.clip(rng.normal(20.0, 12.0, (60, 128)), 0, 255).astype(np.uint8)
    img[10, :] = 200  # one run across the whole row
    img[11, ::2] = 90  # 64 runs of one pixel
    img[12, [0, 127]] = 90  # a run at each end
    extremes = img.max(axis=1).astype(np.int64)
    runs = np.zeros((60 * 65, wb.R_SIZE))
    n = wb.threshold_runs(img, level, extremes, runs)
    want = runs_of(img, False, level, level)
    assert n == len(want) > 100
    np.testing.assert_array_equal(runs[:n, [wb.R_Y, wb.R_XA, wb.R_XB]],
                                  want[:, [wb.R_Y, wb.R_XA, wb.R_XB]])
