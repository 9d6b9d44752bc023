"""The compiled entry points of the ``fast`` detector and of the many-droplet correspondence
write into scratch arrays their callers give them, unchecked per pixel: each checks the sizes
it needs once and raises instead of writing beyond an array (a short scratch once corrupted
the process's memory), and the detector turns that into an ``error`` result."""

from __future__ import annotations

import numpy as np
import pytest

from dropwatch.geometry import correspondence
from dropwatch_plugins.detectors import fast_many, fast_window as fw, window_blobs as wb
from dropwatch_plugins.detectors.fast import FastDetector

GROUND, INK = 200, 60


def drawn_frame() -> np.ndarray:
    """A 200×200 uint8 frame with one dark disk of radius 8 px at (100, 100)."""
    yy, xx = np.mgrid[:200, :200]
    img = np.full((200, 200), GROUND, np.uint8)
    img[(xx - 100) ** 2 + (yy - 100) ** 2 <= 64] = INK
    return img


def window(x0=80, y0=80, x1=120, y1=120, bounds=(0, 0, 200, 200)):
    return fw.window_geometry(x0, y0, x1, y1, bounds, 16, 16, 24, 12)


def scratch(runs: int, blobs: int = wb.MAX_BLOBS):
    return (np.zeros((runs, wb.R_SIZE)), np.zeros(runs, np.int64),
            np.zeros((blobs, wb.B_SIZE)))


def params():
    det = FastDetector()
    return det._params_for(True, 1.0).copy()


def test_the_window_kernel_measures_with_enough_scratch_and_raises_with_too_little():
    img, g, p = drawn_frame(), window(), params()
    need = 40 * (40 // 2 + 1)
    status, _, u, v, *_ = fw.window_kernel(img, g, p, *scratch(need))
    assert status == fw.OK and abs(u - 100.0) < 0.05 and abs(v - 100.0) < 0.05
    for short in (scratch(need - 1), scratch(need, wb.MAX_BLOBS - 1),
                  (np.zeros((need, wb.R_SIZE - 1)), np.zeros(need, np.int64),
                   np.zeros((wb.MAX_BLOBS, wb.B_SIZE)))):
        with pytest.raises(ValueError, match="scratch too small"):
            fw.window_kernel(img, g, p, *short)


def test_the_window_kernel_refuses_a_window_or_strip_beyond_the_frame():
    img, p = drawn_frame(), params()
    runs = scratch(400 * 400)
    with pytest.raises(ValueError, match="window reaches beyond"):
        fw.window_kernel(img, window(180, 80, 220, 120, (0, 0, 240, 200)), p, *runs)
    with pytest.raises(ValueError, match="ground strip reaches beyond"):  # strips at x < 0
        fw.window_kernel(img, window(10, 80, 50, 120, (-40, 0, 200, 200)), p, *runs)
    with pytest.raises(ValueError, match="too short"):
        fw.window_kernel(img, window()[:-1], p, *runs)


def test_plan_view_and_measure_droplets_raise_on_short_scratch():
    contrast = np.zeros((64, 32), np.uint8)
    contrast[20:26, 10:16] = 100
    runs, parent, blobs = scratch(64 * (32 // 2 + 1))
    plan = np.zeros((wb.MAX_BLOBS, fast_many.K_SIZE_COLS))
    drops = np.zeros(wb.MAX_BLOBS, np.int64)
    args = (4, 0, 0, 12.0, 14.0, 4, runs, parent, blobs)
    nb, nd, _, _ = fast_many.plan_view(contrast, 20.0, *args, np.zeros(64, np.int64), plan,
                                       drops)
    assert (nb, nd) == (1, 1)
    with pytest.raises(ValueError, match="row_ext"):
        fast_many.plan_view(contrast, 20.0, *args, np.zeros(63, np.int64), plan, drops)
    with pytest.raises(ValueError, match="scratch too small"):
        fast_many.plan_view(contrast, 20.0, 4, 0, 0, 12.0, 14.0, 4, runs[:100], parent, blobs,
                            np.zeros(64, np.int64), plan, drops)
    img = np.full((256, 128), GROUND, np.uint8)
    sp = np.array([16, 16, 24, 12], np.int64)
    view = np.array([0, 0, 128, 256], np.int64)
    out = np.zeros((1, 8))
    with pytest.raises(ValueError, match="out"):
        fast_many.measure_droplets(img, plan, nb, np.zeros(2, np.int64), 8.0, view, sp,
                                   params(), runs, parent, blobs, np.zeros(fw.G_SIZE), out)
    with pytest.raises(ValueError, match="beyond the plan"):
        fast_many.measure_droplets(img, plan, nb, np.array([5]), 8.0, view, sp, params(),
                                   runs, parent, blobs, np.zeros(fw.G_SIZE), out)
    with pytest.raises(ValueError, match="beyond the frame"):
        fast_many.measure_droplets(img, plan, nb, np.array([0]), 8.0,
                                   np.array([0, 0, 129, 256], np.int64), sp, params(), runs,
                                   parent, blobs, np.zeros(fw.G_SIZE), out)


def test_the_correspondence_passes_raise_on_short_scratch_or_bad_indices():
    uv = np.array([[10.0, 20.0], [30.0, 20.0]])
    prior = correspondence.NozzlePrior([[0.0, 0.0, 0.0], [100.0, 0.0, 0.0]])
    k, F = np.zeros(66), np.eye(3)
    args = (k, F, uv, uv, 7.0, 0.0, correspondence._DOWN, True, prior.xy, prior.order,
            prior.xs, 40.0, 1.5)
    with pytest.raises(ValueError, match="N·M rows"):
        correspondence._pair_up(*args, np.zeros((3, 8)), np.zeros(4, np.int64))
    with pytest.raises(ValueError, match="chosen scratch"):
        correspondence._select(np.zeros((4, 8)), 4, 2, 2, np.zeros(3, np.int64))
    bad = np.zeros((1, 8))
    bad[0, 0] = 2.0  # a real droplet's index beyond the 2 there are
    with pytest.raises(ValueError, match="index out of range"):
        correspondence._select(bad, 1, 2, 2, np.zeros(1, np.int64))
    with pytest.raises(ValueError, match="one per nozzle"):
        correspondence._candidates(*args[:9], prior.order[:1], prior.xs, 40.0, 1.5,
                                   np.zeros((4, 8)))
    with pytest.raises(ValueError, match="one per point"):
        correspondence.nearest_nozzles(uv, prior.xy, 40.0, np.zeros(1, np.int64), np.zeros(2))


def test_a_scratch_fault_in_the_detector_is_an_error_result_not_a_crash():
    """The detector's own scratch reserved too small (as a caller of its compiled kernels
    could): the frame's result says so, the process goes on."""
    from dropwatch.types import DetectStatus, Polarity, ViewRect

    det = FastDetector()
    det._reserve(10)
    det._runs, det._parent = det._runs[:10], det._parent[:10]  # shrink it behind its back
    views = [ViewRect("real", 60, 60, 80, 80)]
    geo = det._geometry_of(60, 60, 140, 140, (60, 60, 140, 140))
    det._geometry[(views[0], (200, 200))] = (geo[0], 0)  # claims to need no runs
    (res,) = det.detect(drawn_frame(), views, Polarity.DARK)
    assert res.status is DetectStatus.ERROR and "scratch too small" in res.message
