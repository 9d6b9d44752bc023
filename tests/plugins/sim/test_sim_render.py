"""The renderer on its own: accuracy of the droplet disk and clipping to views."""

from __future__ import annotations

import numpy as np
import pytest

from dropwatch.types import Polarity, ViewRect
from dropwatch_plugins.sim.render import Capillary, Disk, Ligament, Look, Renderer, ViewContent

VIEWS = (ViewRect("real", 0, 0, 320, 480), ViewRect("mirror", 320, 0, 320, 480))


def _shadow(renderer, content):
    base = renderer.render_electrons([])
    return base - renderer.render_electrons([content])


@pytest.mark.parametrize("sigma_px", [0.5, 3.0])
def test_disk_centroid_and_area_are_exact_to_a_few_thousandths(sigma_px):
    renderer = Renderer(Look(vignetting=0.0), VIEWS, {"real": 1.0, "mirror": 0.8})
    rng = np.random.default_rng(3)
    yy, xx = np.mgrid[0:480, 0:640]
    full_shadow = 200.0 / 255.0 * 10000.0 * 0.85
    for _ in range(10):
        u, v = rng.uniform(100, 220), rng.uniform(100, 380)
        s = _shadow(renderer, ViewContent("real", (Disk(u, v, 12.0, sigma_px),)))
        assert (s * xx).sum() / s.sum() == pytest.approx(u, abs=0.005)
        assert (s * yy).sum() / s.sum() == pytest.approx(v, abs=0.005)
        assert s.sum() / full_shadow == pytest.approx(np.pi * 144.0, rel=1e-3)


def test_motion_smear_keeps_the_centroid_at_mid_flash():
    renderer = Renderer(Look(vignetting=0.0), VIEWS, {"real": 1.0, "mirror": 0.8})
    s = _shadow(renderer, ViewContent("real", (Disk(150.3, 200.7, 12.0, 0.5, (0.0, 6.0)),)))
    yy, xx = np.mgrid[0:480, 0:640]
    assert (s * yy).sum() / s.sum() == pytest.approx(200.7, abs=0.005)
    # Smeared vertically: a 6 px sweep adds 6²/12 = 3 px² to the vertical variance only.
    var_u = (s * (xx - 150.3) ** 2).sum() / s.sum()
    var_v = (s * (yy - 200.7) ** 2).sum() / s.sum()
    assert var_v - var_u == pytest.approx(3.0, abs=0.05)


def test_view_content_is_clipped_to_its_rectangle():
    renderer = Renderer(Look(), VIEWS, {"real": 1.0, "mirror": 0.8})
    # A droplet straddling the mirror edge, drawn in the direct view only.
    s = _shadow(renderer, ViewContent("real", (Disk(318.0, 240.0, 12.0, 0.5),)))
    assert s[:, :320].max() > 1000
    assert np.all(s[:, 320:] == 0)


def test_pixels_outside_both_views_are_dark_mount():
    views = (ViewRect("real", 10, 0, 300, 480), ViewRect("mirror", 330, 0, 300, 480))
    renderer = Renderer(Look(read_noise_e=0.0), views, {"real": 1.0, "mirror": 0.8})
    img = renderer.render([], np.random.default_rng(0))
    assert img[:, :10].max() <= 3 and img[:, 310:330].max() <= 3
    assert img[:, 10:310].mean() > 150


def test_sixteen_bit_output():
    renderer = Renderer(Look(bit_depth=16), VIEWS, {"real": 1.0, "mirror": 0.8})
    img = renderer.render([], np.random.default_rng(0))
    assert img.dtype == np.uint16
    assert 180 * 257 < np.median(img[:, :320]) < 205 * 257


def test_bright_polarity_ground_is_dark():
    renderer = Renderer(Look(polarity=Polarity.BRIGHT), VIEWS, {"real": 1.0, "mirror": 0.8})
    img = renderer.render([], np.random.default_rng(0))
    assert np.median(img) < 20


def test_an_ellipse_covers_its_area_with_its_second_moments():
    renderer = Renderer(Look(vignetting=0.0), VIEWS, {"real": 1.0, "mirror": 0.8})
    full_shadow = 200.0 / 255.0 * 10000.0 * 0.85
    yy, xx = np.mgrid[0:480, 0:640]
    angle = np.radians(30.0)
    rot = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
    semi = np.array([1.25, 0.8])  # axis ratio 1.56, unimodular
    shape = rot @ np.diag(semi) @ rot.T
    u, v, r, sigma = 160.3, 240.6, 10.0, 1.5
    s = _shadow(renderer, ViewContent("real", (Disk(u, v, r, sigma,
                                                    shape=tuple(map(tuple, shape))),)))
    assert s.sum() / full_shadow == pytest.approx(np.pi * r**2, rel=1e-3)
    w = s / s.sum()
    assert (w * xx).sum() == pytest.approx(u, abs=0.005)
    assert (w * yy).sum() == pytest.approx(v, abs=0.005)
    # A uniform ellipse's covariance is (r·S)(r·S)ᵀ/4; the blur adds σ²·I, sampling the
    # pixel-averaged image at pixel centres 1/12 px².
    du, dv = xx - u, yy - v
    cov = np.array([[(w * du * du).sum(), (w * du * dv).sum()],
                    [(w * du * dv).sum(), (w * dv * dv).sum()]])
    np.testing.assert_allclose(cov, (r * shape) @ (r * shape).T / 4.0
                               + (sigma**2 + 1.0 / 12.0) * np.eye(2), atol=0.01)


def test_a_droplet_and_its_tail_are_one_silhouette():
    renderer = Renderer(Look(vignetting=0.0), VIEWS, {"real": 1.0, "mirror": 0.8})
    alone = _shadow(renderer, ViewContent("real", (Disk(160.0, 300.0, 12.0, 0.5),)))
    tail = Ligament(160.0, 100.0, 160.0, 300.0, 4.0, 4.0)
    joined = _shadow(renderer, ViewContent("real", (Disk(160.0, 300.0, 12.0, 0.5, tail=tail),)))
    # No darker where the tail runs into the droplet than the droplet itself: one shadow.
    assert joined.max() == pytest.approx(alone.max(), rel=1e-6)
    # The tail: 4 px wide from the tip down to the droplet's edge (the rest is inside it).
    full_shadow = 200.0 / 255.0 * 10000.0 * 0.85
    extra = (joined - alone).sum() / full_shadow
    assert extra == pytest.approx(4.0 * (200.0 - 12.0), rel=0.01)
    assert joined[150, 160] == pytest.approx(full_shadow, rel=0.01)


def test_the_kept_capillary_layer_follows_the_capillaries():
    """The renderer keeps the capillaries' layer between frames (a head has dozens): a frame
    is the same to the bit as a fresh renderer's, and a moved capillary is drawn where it now
    is, never where it was."""
    def scene(tip_u):
        cap = Capillary(tip_u, 40.0, (0.0, -1.0), 60.0, 0.17, 1.0)
        return [ViewContent("real", (Disk(150.3, 200.7, 12.0, 0.5),), (cap,))]

    kept = Renderer(Look(), VIEWS, {"real": 1.0, "mirror": 0.8})
    for tip_u in (100.0, 100.0, 220.0, 100.0):
        fresh = Renderer(Look(), VIEWS, {"real": 1.0, "mirror": 0.8})
        np.testing.assert_array_equal(kept.render_electrons(scene(tip_u)),
                                      fresh.render_electrons(scene(tip_u)))
    assert not np.array_equal(kept.render_electrons(scene(220.0)),
                              kept.render_electrons(scene(100.0)))


def test_a_disk_reaching_into_a_view_from_outside_is_drawn():
    """Disks wholly outside a view are skipped; one whose blurred edge reaches in is not."""
    renderer = Renderer(Look(vignetting=0.0), VIEWS, {"real": 1.0, "mirror": 0.8})
    empty = renderer.render_electrons([])
    for u_px, drawn in ((330.0, True), (340.0, True), (400.0, False)):
        # Beyond the real view's right edge (x < 320) by 10, 20 and 80 px, radius 12, σ 3.
        image = renderer.render_electrons([ViewContent("real", (Disk(u_px, 200.0, 12.0, 3.0),))])
        assert (not np.array_equal(image, empty)) is drawn, u_px
