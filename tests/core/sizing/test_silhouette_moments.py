"""The hot path's size from one view's moments: a droplet's area is its integrated contrast
whatever the blur, its axes come from the difference of its second moments, a background plane
under it does not bias them, and the standard errors the masks give are the scatter that noise
makes."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dropwatch.sizing.silhouette_moments import MomentWindow, measure_moments, ring_noise
from dropwatch.types import Polarity
from tests.core.sizing.test_silhouette_fit import BG, CONTRAST, GROUND, disk, ellipse, image

N = 96
STEP_8BIT = CONTRAST * BG  # the droplet's full step in grey levels, either polarity


def window_for(r: float, sigma: float, ring: int = 5) -> MomentWindow:
    return MomentWindow.around(r + 3.0 * sigma + 1.0, ring)


def frame(cov, polarity=Polarity.DARK, noise=0.0, seed=0, gradient=0.0) -> np.ndarray:
    img = image(cov, polarity, 8, noise, seed).astype(np.float64)
    yy, xx = np.mgrid[0:cov.shape[0], 0:cov.shape[1]]
    return img + gradient * (xx - N / 2) + 0.5 * gradient * (yy - N / 2)


def measure(img, polarity=Polarity.DARK, window=None, **kw):
    window = window or window_for(10, 3)
    if polarity is Polarity.DARK and "contrast" not in kw:
        kw.setdefault("contrast_ratio", CONTRAST)
    else:
        kw.setdefault("contrast", STEP_8BIT)
    return measure_moments(img, N / 2 - 0.7, N / 2 + 0.6, window, polarity, **kw)


@pytest.mark.parametrize("polarity", list(Polarity))
@pytest.mark.parametrize("r, sigma", [(5, 0.0), (10, 0.5), (10, 3.0), (10, 6.0), (20, 3.0)])
def test_the_area_and_width_of_a_blurred_disk_do_not_depend_on_its_blur(r, sigma, polarity):
    cov = disk(r, sigma, N / 2 - 0.7, N / 2 + 0.6)
    img = image(cov, polarity, 16, 0.0).astype(np.float64) * 255 / 65535  # no 8-bit rounding
    m = measure(img, polarity, window_for(r, sigma))
    assert m.ok, m.why
    assert m.area_px2 == pytest.approx(math.pi * r * r, rel=2e-3)
    assert m.width_px == pytest.approx(2 * r, abs=0.03)
    assert m.height_px == pytest.approx(2 * r, abs=0.03)
    if sigma >= 3:
        assert m.blur_px == pytest.approx(sigma, rel=0.05)
    assert m.u_px == pytest.approx(N / 2 - 0.7, abs=0.01)
    assert m.v_px == pytest.approx(N / 2 + 0.6, abs=0.01)


@pytest.mark.parametrize("a, b, sigma", [(12, 9, 0.0), (9, 12, 3.0), (10, 13, 5.0)])
def test_an_ellipse_gives_its_axes_whatever_its_blur(a, b, sigma):
    cov = ellipse(a, b, sigma, N / 2 - 0.7, N / 2 + 0.6)
    img = image(cov, Polarity.DARK, 16, 0.0).astype(np.float64) * 255 / 65535
    m = measure(img, window=window_for(max(a, b), sigma))
    assert m.ok, m.why
    assert m.width_px == pytest.approx(2 * a, rel=3e-3)
    assert m.height_px == pytest.approx(2 * b, rel=3e-3)


def test_a_background_gradient_does_not_change_the_size():
    cov = disk(10, 3.0, N / 2 - 0.7, N / 2 + 0.6)
    flat = measure(frame(cov))
    # 1.5 grey levels per px along u (and 0.75 along v): 70 levels across the window; the step
    # follows the background level at the droplet, which the plane gives at the centre
    tilted = measure(frame(cov, gradient=1.5), contrast=STEP_8BIT)
    assert flat.ok and tilted.ok
    assert tilted.area_px2 == pytest.approx(flat.area_px2, rel=1e-3)
    assert tilted.width_px == pytest.approx(flat.width_px, rel=1e-3)
    # the plane at the window's centre pixel (47, 49)
    centre = flat.background + 1.5 * (47 - N / 2) + 0.75 * (49 - N / 2)
    assert tilted.background == pytest.approx(centre, abs=0.05)


def test_a_dark_droplets_step_follows_the_background_with_a_ratio():
    cov = disk(10, 3.0, N / 2 - 0.7, N / 2 + 0.6)
    bright, dim = frame(cov), 0.5 * frame(cov)  # the lamp at half power
    assert measure(dim).area_px2 == pytest.approx(measure(bright).area_px2, rel=2e-3)
    # a fixed step would read the dimmer droplet as half the area
    fixed = measure(dim, contrast=STEP_8BIT)
    assert fixed.area_px2 == pytest.approx(0.5 * measure(bright).area_px2, rel=5e-3)


def test_the_area_standard_error_is_the_scatter_noise_makes():
    cov = disk(10, 3.0, N / 2 - 0.7, N / 2 + 0.6)
    sigma_n = 0.02 * STEP_8BIT
    ms = [measure(frame(cov, noise=0.02, seed=k), noise=sigma_n) for k in range(300)]
    areas = np.array([m.area_px2 for m in ms])
    assert areas.mean() == pytest.approx(math.pi * 100, rel=3e-3)
    assert areas.std() == pytest.approx(ms[0].area_se_px2, rel=0.15)


def test_the_ring_noise_is_the_pixel_noise():
    cov = disk(10, 3.0, N / 2 - 0.7, N / 2 + 0.6)
    img = frame(cov, noise=0.02, seed=3, gradient=1.0)
    got = ring_noise(img, N / 2 - 0.7, N / 2 + 0.6, window_for(10, 3))
    assert got == pytest.approx(0.02 * STEP_8BIT, rel=0.1)


def test_a_window_off_the_image_or_without_a_droplet_says_why():
    cov = disk(10, 3.0, N / 2 - 0.7, N / 2 + 0.6)
    img = frame(cov)
    off = measure_moments(img, 5.0, 48.0, window_for(10, 3), Polarity.DARK,
                          contrast_ratio=CONTRAST)
    assert not off.ok and "leaves the image" in off.why and math.isnan(off.area_px2)
    flat = measure(np.full((N, N), BG))
    assert not flat.ok and "no droplet" in flat.why
    none = measure(img, contrast=None, contrast_ratio=None)
    assert not none.ok and "no droplet contrast" in none.why


def test_a_window_with_its_ring_inside_the_droplet_is_refused():
    with pytest.raises(ValueError, match="inner_px >= 1 and ring_px >= 1"):
        MomentWindow(10, 0)


def test_bright_field_uses_the_fixed_step():
    cov = disk(10, 3.0, N / 2 - 0.7, N / 2 + 0.6)
    img = image(cov, Polarity.BRIGHT, 8, 0.0).astype(np.float64)
    m = measure(img, Polarity.BRIGHT)
    assert m.ok and m.area_px2 == pytest.approx(math.pi * 100, rel=3e-3)
    assert m.background == pytest.approx(GROUND, abs=0.5)
