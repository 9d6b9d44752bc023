"""The ``fit`` detector's maximum-likelihood disk fit: its precision against the simulator's own
Cramér–Rao bound, its bias on noiseless frames, the standard error it reports; and the model
functions of :mod:`dropwatch_plugins.detectors.disk_fit` against the renderer's own."""

from __future__ import annotations

import numpy as np
import pytest

from dropwatch.types import Polarity
from dropwatch_plugins.detectors import disk_fit
from dropwatch_plugins.detectors.paper import PaperDetector
from dropwatch_plugins.detectors.subpixel import FitDetector, FitDetectorSettings
from dropwatch_plugins.sim.render import Disk, disk_coverage

from .conftest import FLASH_US, VIEWS

POLARITIES = [Polarity.DARK, Polarity.BRIGHT]
NO_SATELLITES = {"satellite_probability": 0.0}
DELAY_US = 400.0  # the evaluation's: the droplet ~160 px below the nozzle
N_STILL = 40


def still_frames(rig, n: int, nozzle_um=(0.0, 0.0, 0.0)):
    """``n`` frames of droplets at one place (the stage moved once): they differ by noise alone."""
    rig.stage.move_to(*nozzle_um)
    rig.strobe.set_timing(DELAY_US, FLASH_US)
    frames = []
    for _ in range(n):  # loop over frames
        rig.strobe.fire()
        frames.append(rig.camera.grab(1.0))
    return frames


def noiseless_frame(rig, point_um) -> tuple[np.ndarray, dict]:
    """The expected frame (float grey levels, no noise, no quantisation) of a droplet at
    ``point_um`` and its exact image centres."""
    cam = rig.camera
    look = cam.renderer.look
    electrons = cam.renderer.render_electrons(
        cam.droplet_scene(np.asarray(point_um), delay_us=DELAY_US, pulse_width_us=FLASH_US))
    grey = electrons * (255.0 / look.full_well_e) + look.black_level_grey
    return grey.astype(np.float32), cam.centres_px(np.asarray(point_um))


@pytest.mark.parametrize("polarity", POLARITIES, ids=lambda p: p.value)
def test_fit_reaches_the_cramer_rao_bound_and_knows_its_own_error(sim, polarity):
    """40 frames of a droplet that does not move: the scatter of the fitted centres per view and
    axis is within 1.35× the simulator's per-view bound (it is ~1.0–1.1×: the headroom is the
    scatter of a 40-frame σ; paper's is 1.2–1.7×), and the standard error the fit reports
    agrees with the bound."""
    rig = sim(polarity, seed=21, strobe=NO_SATELLITES)
    frames = still_frames(rig, N_STILL)
    bound = rig.camera.position_crlb(frames[0].truth["droplet_um"], delay_us=DELAY_US,
                                     pulse_width_us=FLASH_US)["views"]
    det = FitDetector()
    results = [{r.view: r for r in det.detect(f.image, VIEWS, polarity)} for f in frames]
    for view in ("real", "mirror"):
        assert all(r[view].ok for r in results), [r[view] for r in results if not r[view].ok]
        uv = np.array([(r[view].u_px, r[view].v_px) for r in results])
        crlb = np.array(bound[view]["sigma_px"])
        ratio = uv.std(axis=0, ddof=1) / crlb
        print(f"\n{polarity.value} {view}: σ/CRLB u {ratio[0]:.2f} v {ratio[1]:.2f}")
        assert np.all(ratio < 1.35), (view, ratio)
        reported = np.array([r[view].sigma_px for r in results])
        assert np.all((reported > 0.8 * np.sqrt(np.mean(crlb**2)))
                      & (reported < 1.25 * np.sqrt(np.mean(crlb**2)))), (view, reported, crlb)


@pytest.mark.parametrize("polarity", POLARITIES, ids=lambda p: p.value)
def test_fit_is_unbiased_on_noiseless_frames(sim, polarity):
    """Expected (noiseless) frames over the working volume: the fit lands within 0.002 px of
    the exact centres in both views (the pixel grid, the vignetting, the flash's smear and the
    defocus of the mirror view are modelled); paper's cut centroid misses by up to ~0.01 px."""
    rig = sim(polarity, strobe=NO_SATELLITES)
    rng = np.random.default_rng(3)
    fit, paper = FitDetector(), PaperDetector()
    worst = {"fit": 0.0, "paper": 0.0}
    for _ in range(8):  # loop over droplet positions
        point = (rng.uniform(-150, 150), rng.uniform(-150, 150), rng.uniform(-850, -320))
        image, centres = noiseless_frame(rig, point)
        for name, det in (("fit", fit), ("paper", paper)):
            for r in det.detect(image, VIEWS, polarity):
                assert r.ok, (name, r)
                error = np.abs(np.subtract((r.u_px, r.v_px), centres[r.view])).max()
                worst[name] = max(worst[name], float(error))
    print(f"\n{polarity.value}: worst error fit {worst['fit']:.4f}, paper {worst['paper']:.4f} px")
    assert worst["fit"] < 0.002, worst
    assert worst["paper"] > 2 * worst["fit"], worst


def test_black_level_setting_takes_the_offset_out_of_the_shading(sim):
    """Front-lit, the dim ground is close to the camera's black level: shading the droplet by
    the ground's light without taking the offset out first tilts the blurred mirror image."""
    rig = sim(Polarity.BRIGHT, strobe=NO_SATELLITES)
    image, centres = noiseless_frame(rig, (40.0, -30.0, -420.0))
    errors = {}
    for black in (2.0, 0.0):  # the simulated camera's offset, and none
        det = FitDetector(FitDetectorSettings(black_level_grey=black))
        mirror = next(r for r in det.detect(image, VIEWS, Polarity.BRIGHT) if r.view == "mirror")
        errors[black] = float(np.hypot(mirror.u_px - centres["mirror"][0],
                                       mirror.v_px - centres["mirror"][1]))
    assert errors[2.0] < 0.001 and errors[0.0] > 3 * errors[2.0], errors


@pytest.mark.parametrize("theta", [0.0, 0.3, np.pi / 4, 1.2])
def test_pixel_coverage_is_the_area_of_the_square_inside_the_edge(theta):
    a, b = abs(np.cos(theta)), abs(np.sin(theta))
    d = np.linspace(-1.0, 1.0, 21)
    offs = (np.arange(400) + 0.5) / 400 - 0.5
    gx, gy = np.meshgrid(offs, offs)
    along = (gx * np.cos(theta) + gy * np.sin(theta)).ravel()  # sub-pixels along the normal
    brute = np.array([(along + di < 0).mean() for di in d])
    normal = (np.full_like(d, a), np.full_like(d, b))
    cov, slope = disk_fit.pixel_coverage(d, *normal)
    assert np.abs(cov - brute).max() < 3e-3  # the brute force's own resolution
    h = 1e-6
    numeric = (disk_fit.pixel_coverage(d + h, *normal)[0]
               - disk_fit.pixel_coverage(d - h, *normal)[0]) / (2 * h)
    assert np.abs(slope - numeric).max() < 1e-6
    assert slope.sum() * (d[1] - d[0]) == pytest.approx(-1.0, abs=0.02)  # falls from 1 to 0


@pytest.mark.parametrize("sigma_px, sweep_px", [(0.5, 0.8), (0.5, 0.0), (3.06, 0.79)])
def test_disk_image_is_the_renderers_disk_and_its_derivatives_are_right(sigma_px, sweep_px):
    """The model against the renderer's own disk (supersampled coverage, sweep, cv2 blur):
    within 1 % of the contrast; the derivatives against central differences (to 2 %: they
    leave out the turn of the edge's normal, which only slows Gauss–Newton)."""
    u, v, radius = 30.37, 31.81, 12.0
    row0, col0, patch = disk_coverage(Disk(u, v, radius, sigma_px, (0.0, sweep_px)))
    rendered = np.zeros((64, 64))
    rendered[row0:row0 + patch.shape[0], col0:col0 + patch.shape[1]] = patch
    params = [u, v, radius, sigma_px, sweep_px]
    model, *derivatives = disk_fit.disk_image((64, 64), *params)
    assert np.abs(model - rendered).max() < 0.01
    for i, analytic in enumerate(derivatives):  # x0, y0, R, σ, sweep
        if i == 4 and sweep_px == 0.0:
            continue  # even in the sweep: no slope at zero
        h = 1e-4
        up, down = list(params), list(params)
        up[i] += h
        down[i] -= h
        numeric = (disk_fit.disk_image((64, 64), *up, with_derivatives=False)[0]
                   - disk_fit.disk_image((64, 64), *down, with_derivatives=False)[0]) / (2 * h)
        assert np.abs(analytic - numeric).max() < 0.02 * np.abs(numeric).max() + 1e-6, i


def test_fit_disk_recovers_its_own_model_under_shading():
    """A noiseless image of the model itself, under a strong shading tilt, from a start 0.3 px
    and 10 % off: the parameters come back exactly."""
    shape = (50, 52)
    truth = dict(x=25.3, y=24.6, radius=11.5, sigma=1.2, sweep=0.9, contrast=-0.8, level=180.0)
    yy, xx = np.mgrid[0:shape[0], 0:shape[1]]
    shading = 1.0 + 0.004 * (xx - 25) - 0.003 * (yy - 25)
    d = disk_fit.disk_image(shape, truth["x"], truth["y"], truth["radius"], truth["sigma"],
                            truth["sweep"], with_derivatives=False)[0]
    image = 2.0 + truth["level"] * shading * (1.0 + truth["contrast"] * d)
    use = np.hypot(xx - 25, yy - 25) < 22
    fit = disk_fit.fit_disk(image, use, shading, (25.6, 24.3, 12.5, 1.4), black_grey=2.0)
    assert fit.converged, fit
    assert abs(fit.x_px - truth["x"]) < 1e-5 and abs(fit.y_px - truth["y"]) < 1e-5, fit
    assert fit.radius_px == pytest.approx(truth["radius"], abs=1e-4)
    assert fit.sigma_px == pytest.approx(truth["sigma"], abs=1e-3)
    assert fit.sweep_px == pytest.approx(truth["sweep"], abs=1e-2)
    assert fit.contrast == pytest.approx(truth["contrast"], abs=1e-5)
    assert fit.level_grey == pytest.approx(truth["level"], rel=1e-6)
    assert fit.evaluations < 15, fit


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_a_window_without_an_edge_ends_the_fit_with_its_blur_bounded(seed):
    # No droplet at all, or one blurred far beyond its window: the blur used to grow without end
    # (np.arange 'Maximum allowed size exceeded', or minutes and a gigabyte on a real frame).
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[:64, :64]
    flat = 200 + rng.normal(0, 2, (64, 64))
    broad = flat - 150 * np.exp(-((xx - 32) ** 2 + (yy - 32) ** 2) / (2 * 25.0**2))
    use, shading = np.ones((64, 64), bool), np.ones((64, 64))
    for values in (flat, broad):
        fit = disk_fit.fit_disk(values, use, shading, (32.0, 32.0, 8.0 + seed, 2.0))
        assert not fit.converged and fit.message
        assert fit.sigma_px <= 64 / 4 and fit.radius_px <= np.hypot(64, 64) / 2
        assert fit.evaluations <= 50
