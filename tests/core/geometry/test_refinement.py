"""Non-linear refinement of P (geometric error) with optional radial distortion."""

import numpy as np
import pytest

from dropwatch.geometry import refinement, stereo
from dropwatch.geometry.calibration import cube_points_um, grid_points_um

from helpers import look_at_camera

P_TRUE = look_at_camera((0, -50_000, 0), (0, 0, 0))
Q_TRUE = look_at_camera((-50_000, 800, 30), (0, 0, 0), pp=(480, 240))
IMAGE_CENTRE = (320.0, 240.0)
# k1 (at DISTORTION_SCALE_PX) shifting the corner of a 640×480 image (400 px from the centre)
# by 1 px: k1 · (400/1000)² · 400 = 1.
K1_TRUE = 1.0 / (400.0 * (400.0 / refinement.DISTORTION_SCALE_PX) ** 2)
SIGMA_PX = 0.02


def relative_change(A, B):
    A = A / np.linalg.norm(A)
    B = B / np.linalg.norm(B)
    return min(np.abs(A - B).max(), np.abs(A + B).max())


def test_distortion_model_round_trips_and_has_the_intended_corner_shift():
    corner = np.array([[0.0, 0.0], [640.0, 480.0], [640.0, 0.0]])
    shifted = refinement.distort_px(corner, [K1_TRUE], IMAGE_CENTRE)
    assert np.allclose(np.linalg.norm(shifted - corner, axis=1), 1.0)
    uv = np.random.default_rng(0).uniform(0, 640, (50, 2))
    for k in ([K1_TRUE], [K1_TRUE, -0.02], [-0.05, 0.01]):
        back = refinement.undistort_px(refinement.distort_px(uv, k, IMAGE_CENTRE), k, IMAGE_CENTRE)
        assert np.abs(back - uv).max() < 1e-9
    assert np.allclose(refinement.undistort_px([[320.0, 240.0]], [K1_TRUE], IMAGE_CENTRE),
                       [[320.0, 240.0]])


def test_principal_point_from_rq():
    assert np.allclose(refinement.principal_point_px(Q_TRUE), (480, 240))
    assert np.allclose(refinement.principal_point_px(-3.0 * P_TRUE), IMAGE_CENTRE)


def test_noise_free_points_leave_the_dlt_unchanged():
    world = cube_points_um((10.0, -20.0, 5.0), 400.0)
    uv = stereo.project(P_TRUE, world)
    P0 = stereo.dlt_projection(world, uv)
    P, k, report = refinement.refine_projection(P0, world, uv)
    assert relative_change(P, P0) < 1e-9
    assert np.all(k == 0) and report.converged
    assert report.rms_after_px < 1e-9


def test_pixel_noise_refinement_is_no_worse_than_dlt_in_rms_and_in_3d():
    world = cube_points_um((0, 0, 0), 400.0)
    held_out = grid_points_um((0, 0, 0), 360.0, 6)
    rng = np.random.default_rng(7)
    err_dlt, err_ref = [], []
    for _ in range(10):
        uv_a = stereo.project(P_TRUE, world) + rng.normal(0, 0.05, (27, 2))
        uv_b = stereo.project(Q_TRUE, world) + rng.normal(0, 0.05, (27, 2))
        fitted = {}
        for name, uv in (("a", uv_a), ("b", uv_b)):
            P0 = stereo.dlt_projection(world, uv)
            P, _, report = refinement.refine_projection(P0, world, uv)
            assert report.converged
            assert report.rms_after_px <= report.rms_before_px + 1e-12
            assert report.rms_before_px == pytest.approx(
                stereo.rms(stereo.reprojection_errors_px(P0, world, uv)))
            assert report.rms_after_px == pytest.approx(
                stereo.rms(stereo.reprojection_errors_px(P, world, uv)))
            fitted[name] = (P0, P)
        ha = stereo.project(P_TRUE, held_out) + rng.normal(0, 0.05, (len(held_out), 2))
        hb = stereo.project(Q_TRUE, held_out) + rng.normal(0, 0.05, (len(held_out), 2))
        for i, errs in ((0, err_dlt), (1, err_ref)):
            X, _ = stereo.triangulate(fitted["a"][i], fitted["b"][i], ha, hb)
            errs.append(np.linalg.norm(X - held_out, axis=1).mean())
    assert np.mean(err_ref) <= np.mean(err_dlt) * 1.001


@pytest.fixture
def distorted():
    """Both views with radial distortion k1 about their principal points, plus 0.02 px noise;
    a 1.1 mm grid fills most of the 640×480 frame so the distortion is visible."""
    rng = np.random.default_rng(1)
    world = grid_points_um((0, 0, 0), 1100.0, 5)
    views = []
    for P_true, centre in ((P_TRUE, IMAGE_CENTRE), (Q_TRUE, (480.0, 240.0))):
        uv = refinement.distort_px(stereo.project(P_true, world), [K1_TRUE], centre)
        views.append(uv + rng.normal(0, SIGMA_PX, uv.shape))
    return world, views


def test_radial_refinement_recovers_k1_and_removes_the_systematic_residual(distorted):
    world, (uv, _) = distorted
    noise_rms = SIGMA_PX * np.sqrt(2)  # Euclidean RMS of isotropic per-axis noise
    P0 = stereo.dlt_projection(world, uv)
    _, _, plain = refinement.refine_projection(P0, world, uv)
    assert plain.rms_after_px > 2.5 * noise_rms  # a projective P cannot absorb the distortion
    P, k, report = refinement.refine_projection(P0, world, uv, radial=True)
    assert report.converged and report.n_radial == 1 and k[1] == 0
    assert report.rms_before_px > 2.5 * noise_rms
    assert report.rms_after_px < 1.1 * noise_rms
    assert k[0] == pytest.approx(K1_TRUE, rel=0.10)
    assert np.hypot(*np.subtract(report.centre_px, IMAGE_CENTRE)) < 50  # RQ principal point


def test_triangulating_undistorted_centroids_with_refined_pair_beats_dlt(distorted):
    world, (uv_a, uv_b) = distorted
    fits = []
    for uv in (uv_a, uv_b):
        P0 = stereo.dlt_projection(world, uv)
        fits.append((P0,) + refinement.refine_projection(P0, world, uv, radial=True))
    (Pa0, Pa, ka, ra), (Pb0, Pb, kb, rb) = fits
    held_out = grid_points_um((30, -20, 10), 1000.0, 4)
    ha = refinement.distort_px(stereo.project(P_TRUE, held_out), [K1_TRUE], IMAGE_CENTRE)
    hb = refinement.distort_px(stereo.project(Q_TRUE, held_out), [K1_TRUE], (480.0, 240.0))
    X_dlt, _ = stereo.triangulate(Pa0, Pb0, ha, hb)
    X_ref, _ = stereo.triangulate(
        Pa, Pb, refinement.undistort_px(ha, ka, ra.centre_px), refinement.undistort_px(hb, kb, rb.centre_px))
    err_dlt = np.linalg.norm(X_dlt - held_out, axis=1).mean()
    err_ref = np.linalg.norm(X_ref - held_out, axis=1).mean()
    assert err_ref < 0.5 * err_dlt


def test_rejects_bad_input():
    world = cube_points_um((0, 0, 0), 400.0)
    uv = stereo.project(P_TRUE, world)
    with pytest.raises(ValueError, match="radial"):
        refinement.refine_projection(P_TRUE, world, uv, radial=3)
    with pytest.raises(stereo.GeometryError, match="at least 6"):
        refinement.refine_projection(P_TRUE, world[:5], uv[:5])


def test_undistorting_one_point_agrees_with_the_batch_and_inverts_the_lens():
    rng = np.random.default_rng(3)
    uv = rng.uniform(0, 640, (50, 2))
    for k in ((0.05,), (0.05, -0.01), (-0.02, 0.0)):
        batch = refinement.undistort_px(uv, k, (319.5, 239.5))
        one = np.array([refinement.undistort_px(p, k, (319.5, 239.5)) for p in uv])
        assert np.allclose(one, batch, rtol=0, atol=1e-9)
        assert np.allclose(refinement.distort_px(one, k, (319.5, 239.5)), uv, rtol=0, atol=1e-9)
    assert np.array_equal(refinement.undistort_px(np.array([319.5, 239.5]), (0.05,), (319.5, 239.5)),
                          [319.5, 239.5])
    assert np.isnan(refinement.undistort_px(np.array([np.nan, 1.0]), (0.05,), (0, 0))).all()
