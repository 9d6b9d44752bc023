"""A droplet's silhouette measured from one view's patch, blur removed: a disk or an ellipse
blurred by a Gaussian σ (the simulated rig's renderer, or an exact supersampled render) gives its
true width, height, per-row widths and σ, where the naive 50 % contour is biased."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from dropwatch.sizing.silhouette_fit import SilhouetteStatus, measure_silhouette
from dropwatch.types import Polarity
from dropwatch_plugins.sim.render import Disk, disk_coverage

N = 96
BG, GROUND, CONTRAST = 200.0, 20.0, 0.85


def place(row0: int, col0: int, cov: np.ndarray, n: int) -> np.ndarray:
    out = np.zeros((n, n))
    r0, c0 = max(row0, 0), max(col0, 0)
    r1, c1 = min(row0 + cov.shape[0], n), min(col0 + cov.shape[1], n)
    out[r0:r1, c0:c1] = cov[r0 - row0:r1 - row0, c0 - col0:c1 - col0]
    return out


def disk(r, sigma, u=47.3, v=48.6, n=N):
    """Coverage by the simulated rig's own droplet renderer."""
    return place(*disk_coverage(Disk(u, v, r, sigma)), n)


def ellipse(a, b, sigma, u=47.3, v=48.6, n=N, sub=8):
    """Exact coverage: an 8x supersampled axis-aligned ellipse, pixel-averaged, then blurred."""
    offs = (np.arange(n * sub) + 0.5) / sub - 0.5
    inside = ((offs[None, :] - u) / a) ** 2 + ((offs[:, None] - v) / b) ** 2 <= 1.0
    cov = inside.reshape(n, sub, n, sub).mean(axis=(1, 3))
    return cv2.GaussianBlur(cov, (0, 0), sigma, borderType=cv2.BORDER_CONSTANT) if sigma else cov


def image(cov, polarity=Polarity.DARK, bits=8, noise=0.0, seed=0):
    """Grey levels on the 8-bit scale (a shadow or a glint), noise as a fraction of the
    contrast, quantised to ``bits``."""
    if polarity is Polarity.DARK:
        grey = BG * (1 - CONTRAST * cov)
    else:
        grey = GROUND + CONTRAST * BG * cov
    grey = grey + np.random.default_rng(seed).normal(0, noise * CONTRAST * BG, cov.shape)
    top = (1 << bits) - 1
    return np.clip(np.rint(grey * top / 255), 0, top).astype(np.uint8 if bits == 8 else np.uint16)


@pytest.mark.parametrize("polarity", list(Polarity))
@pytest.mark.parametrize("bits", [8, 16])
@pytest.mark.parametrize("r, sigma", [(10, 0.0), (10, 1.0), (10, 6.0), (20, 3.0), (35, 6.0)])
def test_a_blurred_disk_gives_its_true_diameter_and_blur(r, sigma, bits, polarity):
    n = N if r < 30 else 128  # a 35 px disk blurred by 6 px needs the larger window
    cov = disk(r, sigma, n / 2 - 0.7, n / 2 + 0.6, n)
    sil = measure_silhouette(image(cov, polarity, bits), n // 2, n // 2, polarity, n)
    assert sil.status is SilhouetteStatus.OK, sil.why
    assert abs(sil.width_px / (2 * r) - 1) <= 0.005
    assert abs(sil.height_px / (2 * r) - 1) <= 0.005
    if sigma >= 1:
        assert abs(sil.blur_px / sigma - 1) <= 0.10
    else:
        assert sil.blur_px < 0.5  # only the renderer's sub-pixel antialiasing ramp
    assert sil.contrast == pytest.approx(CONTRAST * BG * ((1 << bits) - 1) / 255, rel=0.01)


def test_the_naive_half_contour_is_biased_and_the_correction_removes_it():
    r, sigma = 10, 6.0
    sil = measure_silhouette(image(disk(r, sigma)), 47, 49, Polarity.DARK, N)
    naive_error = abs(sil.naive_width_px - 2 * r)
    corrected_error = abs(sil.width_px - 2 * r)
    # the 50 % contour of a blurred disk lies inside it by about σ²/(2r): 3.6 px of 20 here
    assert naive_error > 0.15 * 2 * r
    assert naive_error >= 5 * corrected_error


def r50(r, sigma):
    """The exact 50 % radius of a disk blurred by σ: a 2-D Gaussian around it falls inside the
    disk with probability ½ (a noncentral χ² law with 2 degrees of freedom)."""
    from scipy.optimize import brentq
    from scipy.stats import ncx2
    return brentq(lambda p: ncx2.cdf(r**2 / sigma**2, 2, p**2 / sigma**2) - 0.5, 1e-3, r)


def test_the_naive_width_is_the_exact_half_contour_of_the_blurred_disk():
    sil = measure_silhouette(image(disk(10, 6.0, 47.0, 48.0)), 47, 48, Polarity.DARK, N)
    assert sil.naive_width_px == pytest.approx(2 * r50(10, 6.0), abs=0.2)  # 15.5 px, not 20
    assert 20 - r50(20, 3.0) == pytest.approx(3.0**2 / (2 * 20), rel=0.05)  # σ²/(2r) when σ ≪ r


@pytest.mark.parametrize("polarity", list(Polarity))
@pytest.mark.parametrize("a, b, sigma", [(13.0, 10.0, 2.0), (10.0, 13.0, 4.0), (26.0, 20.0, 6.0)])
def test_an_ellipse_gives_its_width_and_height(a, b, sigma, polarity):
    sil = measure_silhouette(image(ellipse(a, b, sigma), polarity), 47, 49, polarity, N)
    assert sil.status is SilhouetteStatus.OK, sil.why
    assert abs(sil.width_px / (2 * a) - 1) <= 0.01
    assert abs(sil.height_px / (2 * b) - 1) <= 0.01
    assert abs(sil.blur_px / sigma - 1) <= 0.10


@pytest.mark.parametrize("r, sigma", [(20, 0.0), (20, 3.0), (10, 6.0), (30, 6.0)])
def test_per_row_widths_of_a_disk_follow_its_chords(r, sigma):
    sil = measure_silhouette(image(disk(r, sigma)), 47, 49, Polarity.DARK, N)
    h = np.array(sil.row_heights_px)
    w = np.array(sil.row_widths_px)
    away = np.abs(h) <= 0.7 * r
    assert away.sum() >= int(1.3 * r)  # every row away from the poles is measured
    assert np.abs(w[away] - 2 * np.sqrt(r**2 - h[away] ** 2)).max() <= 0.3
    assert sil.v_px == pytest.approx(48.6, abs=0.02)


@pytest.mark.parametrize("r, sigma", [(10, 3.0), (20, 3.0), (25, 6.0)])
def test_noisy_images_still_measure_within_one_percent(r, sigma):
    for seed in range(3):
        img = image(disk(r, sigma), Polarity.DARK, 16, noise=0.02, seed=seed)
        sil = measure_silhouette(img, 47, 49, Polarity.DARK, N)
        assert sil.status is SilhouetteStatus.OK, sil.why
        assert abs(sil.width_px / (2 * r) - 1) <= 0.01
        assert abs(sil.height_px / (2 * r) - 1) <= 0.01


def test_a_droplet_touching_the_window_border_is_not_measured():
    sil = measure_silhouette(image(disk(15, 1.0, 10.0, 48.0)), 10, 48, Polarity.DARK, N)
    assert sil.status is SilhouetteStatus.BORDER and "border" in sil.why
    assert math.isnan(sil.width_px)


def test_a_flat_window_has_no_contrast():
    flat = image(np.zeros((N, N)), noise=0.02)
    assert measure_silhouette(flat, 48, 48, Polarity.DARK).status is SilhouetteStatus.NO_CONTRAST


def test_a_clipped_droplet_is_saturated():
    grey = GROUND + 2.0 * BG * disk(15, 1.0)  # a glint far over the top code
    img = np.clip(np.rint(grey), 0, 255).astype(np.uint8)
    sil = measure_silhouette(img, 47, 49, Polarity.BRIGHT)
    assert sil.status is SilhouetteStatus.SATURATED and "clipped" in sil.why


def test_two_droplets_in_the_window_are_several():
    cov = disk(10, 1.0, 30.0, 48.0) + disk(8, 1.0, 70.0, 48.0)
    sil = measure_silhouette(image(cov), 30, 48, Polarity.DARK)
    assert sil.status is SilhouetteStatus.SEVERAL and "2 blobs" in sil.why


def test_the_window_is_cut_from_a_larger_frame_and_the_centre_is_in_frame_pixels():
    frame = np.full((300, 400), BG)
    frame[150:246, 200:296] = BG * (1 - CONTRAST * disk(12, 2.0))
    sil = measure_silhouette(frame, 247, 199, Polarity.DARK, 96)  # a float frame
    assert sil.status is SilhouetteStatus.OK, sil.why
    assert (sil.u_px, sil.v_px) == pytest.approx((247.3, 198.6), abs=0.02)
    assert sil.width_px == pytest.approx(24.0, rel=0.005)


@pytest.mark.parametrize("args, words", [
    ((np.zeros((4, 4, 3)), 1, 1), "2-D"),
    ((np.zeros((50, 50)), math.nan, 1), "not finite"),
])
def test_wrong_arguments_are_one_line_errors(args, words):
    with pytest.raises(ValueError, match=words):
        measure_silhouette(*args, Polarity.DARK)
    with pytest.raises(ValueError, match="window_px"):
        measure_silhouette(np.zeros((50, 50)), 1, 1, Polarity.DARK, 4)


@pytest.mark.parametrize("p", [(20.3, 17.2, 10.0, 8.0, 2.0), (20.3, 17.2, 10.0, 11.0, 0.3),
                               (19.0, 16.0, 6.0, 5.0, 5.0)])
def test_the_fits_analytic_jacobian_is_the_models_derivative(p):
    from dropwatch.sizing.silhouette_fit_model import ellipse_and_jacobian, n_nodes
    xx, yy = np.arange(40.0), np.arange(35.0)
    nodes = n_nodes(p[3], p[4])  # fixed, as in a fit
    _, jac = ellipse_and_jacobian(xx, yy, *p, nodes=nodes)
    for k in range(5):
        hi, lo = list(p), list(p)
        hi[k] += 1e-6
        lo[k] -= 1e-6
        fd = (ellipse_and_jacobian(xx, yy, *hi, jacobian=False, nodes=nodes)[0]
              - ellipse_and_jacobian(xx, yy, *lo, jacobian=False, nodes=nodes)[0]) / 2e-6
        assert np.abs(fd - jac[k]).max() <= 1e-6 * max(np.abs(fd).max(), 1e-3), k


@pytest.mark.parametrize("b, sigma", [(10.0, 1.0), (30.0, 1.0), (30.0, 3.0), (30.0, 6.0)])
def test_fewer_quadrature_nodes_for_a_blurred_droplet_keep_the_model_exact(b, sigma):
    from dropwatch.sizing.silhouette_fit_model import (blurred_ellipse, ellipse_and_jacobian,
                                                       n_nodes)
    xx = yy = np.arange(90.0)
    dense = ellipse_and_jacobian(xx, yy, 45.3, 44.6, b, b, sigma, False, nodes=4000)[0]
    assert n_nodes(b, sigma) <= max(16, 4 * b)  # never more than 2 per px of height
    assert np.abs(blurred_ellipse(xx, yy, 45.3, 44.6, b, b, sigma) - dense).max() <= 1e-6


def test_a_droplet_blurred_past_its_plateau_is_sized_with_the_contrast_a_sharp_view_knows():
    # A 20 µm droplet of a mirror view: 8 px across, σ 3.5 px: no pixel sees its full shadow,
    # and a fit that must find the contrast too trades it against the size. Held at the
    # fraction of the light the droplet blocks (what the sharp view measures), it does not.
    r, sigma = 4.0, 3.5
    cov = disk(r, sigma, N / 2 - 0.7, N / 2 + 0.6)
    errors = {"free": [], "held": []}
    for seed in range(12):
        img = image(cov, Polarity.DARK, 8, 0.012, seed)
        free = measure_silhouette(img, N // 2, N // 2, Polarity.DARK, N)
        held = measure_silhouette(img, N // 2, N // 2, Polarity.DARK, N, contrast_ratio=CONTRAST)
        assert free.ok and held.ok, (free.why, held.why)
        errors["free"].append(abs(free.width_px / (2 * r) - 1))
        errors["held"].append(abs(held.width_px / (2 * r) - 1))
        assert held.contrast == pytest.approx(CONTRAST * held.background, rel=0.01)
    assert np.mean(errors["held"]) < 0.02
    assert np.mean(errors["held"]) < 0.5 * np.mean(errors["free"])


def test_a_held_contrast_is_for_a_dark_droplet_and_a_fraction():
    cov = disk(10, 1.0)
    with pytest.raises(ValueError, match="contrast_ratio 1.5 needs a dark droplet"):
        measure_silhouette(image(cov), 47, 48, Polarity.DARK, N, contrast_ratio=1.5)
    with pytest.raises(ValueError, match="needs a dark droplet"):
        measure_silhouette(image(cov, Polarity.BRIGHT), 47, 48, Polarity.BRIGHT, N,
                           contrast_ratio=0.5)
