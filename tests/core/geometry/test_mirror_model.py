"""The mirror-constrained calibration model (Q = P·M) on exact synthetic rigs.

The rig is built like the real one: a 2.5 µm/px lens at 50 mm working distance (f = 20 000 px,
640×480 frame), the direct view left of the frame centre and the mirror view right of it, a
flat mirror at 45° to the optical axis (slightly tilted so it is not a special case), and the
paper's 27 targets on a 400 µm cube. 3-D errors are measured on held-out points triangulated
from their *exact* centroids, so they are the error the calibration itself makes (µm).
"""


import numpy as np
import pytest

from dropwatch.geometry import mirror_model, refinement, stereo
from dropwatch.geometry.calibration import cube_points_um, grid_points_um

F_PX = 50_000.0 / 2.5  # working distance / (µm per px)
PP_PX = (319.5, 239.5)  # principal point = frame centre (pixel centres at integers)
AIM_UM = np.zeros(3)
SIGMA_PX = 0.05
# Radial distortion about the principal point: 0.1 moves a centroid 240 px from the centre
# (the outer edge of the views) by 1.4 px, and one 160 px away (the views' centres) by 0.4 px.
K1_TRUE = 0.1
WORLD_UM = cube_points_um(AIM_UM, 400.0)
HELD_OUT_UM = grid_points_um(AIM_UM, 360.0, 6)  # 216 points, none of them a calibration target
# Few targets: the cube's 8 vertices and its centre; and 7 (4 vertices, centre, 2 edge mids).
VERTICES_AND_CENTRE = [0, 2, 6, 8, 18, 20, 24, 26, 13]
SEVEN = [0, 8, 20, 24, 13, 2, 6]


def look_along_y() -> np.ndarray:
    """World→camera rotation of a camera looking along +Y, image u along +X, v along −Z."""
    return np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])


def rig_truth():
    """(P, normal, distance_um, Q) of the rig: P = K R [I | −C] with the aim imaged at
    u = 159.5 px, and a vertical mirror at 45° tilted 0.5°, 570 µm from the aim, so the aim's
    reflection images near u = 479.5 px. Q = K R H [I | −C'] is built as the *virtual camera*
    (reflected centre C', improper rotation R·H), independently of P·M."""
    K = np.array([[F_PX, 0.0, PP_PX[0]], [0.0, F_PX, PP_PX[1]], [0.0, 0.0, 1.0]])
    R = look_along_y()
    C = AIM_UM + np.array([(PP_PX[0] - 159.5) * 2.5, -50_000.0, 0.0])
    a, t = np.radians(45.0), np.radians(0.5)
    normal = -np.array([np.cos(a) * np.cos(t), np.sin(a) * np.cos(t), np.sin(t)])
    distance_um = float(normal @ (AIM_UM - 570.0 * normal))  # the camera side is n·X > d
    H = np.eye(3) - 2.0 * np.outer(normal, normal)
    C_virtual = C - 2.0 * (normal @ C - distance_um) * normal
    P = K @ R @ np.hstack([np.eye(3), -C[:, None]])
    Q = K @ R @ H @ np.hstack([np.eye(3), -C_virtual[:, None]])
    return P, normal, distance_um, Q


P_TRUE, N_TRUE, D_TRUE_UM, Q_TRUE = rig_truth()


def observe(world_um, rng=None, sigma_px=0.0, k1=0.0, sigma_mirror_px=None):
    """Centroids of ``world_um`` in both views, with radial distortion k1 about the principal
    point and Gaussian noise of σ per axis (the mirror view's own σ if given)."""
    views = []
    for M, s in ((P_TRUE, sigma_px), (Q_TRUE, sigma_px if sigma_mirror_px is None
                                      else sigma_mirror_px)):
        uv = refinement.distort_px(stereo.project(M, world_um), [k1], PP_PX)
        views.append(uv if s == 0 else uv + rng.normal(0, s, uv.shape))
    return views


def held_out_error_um(triangulate, k1=0.0) -> float:
    """Mean 3-D error (µm) over the held-out grid triangulated from its exact centroids."""
    X, _ = triangulate(*observe(HELD_OUT_UM, k1=k1))
    return float(np.linalg.norm(X - HELD_OUT_UM, axis=1).mean())


def dlt_pair(world_um, uv_real, uv_mirror):
    P0 = stereo.dlt_projection(world_um, uv_real)
    Q0 = stereo.dlt_projection(world_um, uv_mirror)
    return lambda a, b: stereo.triangulate(P0, Q0, a, b)


def angle_rad(a, b) -> float:
    return float(np.arccos(np.clip(abs(a @ b) / np.linalg.norm(a) / np.linalg.norm(b), -1, 1)))


# --- the reflection ----------------------------------------------------------------------------

def test_reflection_matrix_is_an_involution_fixing_the_plane():
    M = mirror_model.reflection_matrix(N_TRUE, D_TRUE_UM)
    assert np.allclose(M @ M, np.eye(4), atol=1e-12)
    assert np.linalg.det(M[:3, :3]) == pytest.approx(-1.0)
    on_plane = D_TRUE_UM * N_TRUE + np.cross(N_TRUE, [0.0, 0.0, 1.0]) * 123.0
    assert np.allclose(M @ np.append(on_plane, 1), np.append(on_plane, 1), atol=1e-9)
    off = on_plane + 7.0 * N_TRUE
    assert np.allclose((M @ np.append(off, 1))[:3], on_plane - 7.0 * N_TRUE, atol=1e-9)
    # A non-unit normal describes the same plane.
    assert np.allclose(mirror_model.reflection_matrix(3 * N_TRUE, 3 * D_TRUE_UM), M)
    with pytest.raises(stereo.GeometryError, match="normal"):
        mirror_model.reflection_matrix([0, 0, 0], 1.0)


def test_the_virtual_camera_is_the_real_one_times_the_reflection():
    assert np.allclose(P_TRUE @ mirror_model.reflection_matrix(N_TRUE, D_TRUE_UM), Q_TRUE,
                       rtol=0, atol=1e-12 * np.abs(Q_TRUE).max())


def test_plane_from_a_pair_is_the_bisector_of_the_centres_and_signed_toward_the_camera():
    n, d = mirror_model.mirror_plane_from_pair(P_TRUE, Q_TRUE)
    assert np.allclose(n, N_TRUE, atol=1e-9)
    assert d == pytest.approx(D_TRUE_UM, abs=1e-6)
    assert n @ mirror_model.camera_centre_um(P_TRUE) > d
    # Swapped, the same plane, signed toward the first argument's centre (taken as the camera).
    n2, d2 = mirror_model.mirror_plane_from_pair(Q_TRUE, P_TRUE)
    assert np.allclose(n2, -n, atol=1e-9) and d2 == pytest.approx(-d, abs=1e-6)
    with pytest.raises(stereo.GeometryError, match="coincide"):
        mirror_model.mirror_plane_from_pair(P_TRUE, 2 * P_TRUE)


# --- fits -------------------------------------------------------------------------------------

def test_noise_free_fit_recovers_q_equals_p_m_and_the_plane():
    uv_real, uv_mirror = observe(WORLD_UM)
    fit = mirror_model.fit_mirror_model(WORLD_UM, uv_real, uv_mirror)
    assert fit.converged and fit.n_params == 14 and np.all(fit.k == 0)
    grid = grid_points_um(AIM_UM, 600.0, 5)
    assert np.abs(stereo.project(fit.P, grid) - stereo.project(P_TRUE, grid)).max() < 1e-6
    assert np.abs(stereo.project(fit.Q, grid) - stereo.project(Q_TRUE, grid)).max() < 1e-6
    assert np.allclose(fit.Q, fit.P @ fit.M, rtol=0, atol=1e-12 * np.abs(fit.Q).max())
    assert angle_rad(fit.normal, N_TRUE) < 1e-6 and fit.normal @ N_TRUE > 0
    assert fit.distance_um == pytest.approx(D_TRUE_UM, abs=1e-3)
    assert max(fit.rms_px.values()) < 1e-9
    # Scaled like the DLT: unit third-row direction, positive depth, for both matrices.
    for A in (fit.P, fit.Q):
        assert np.linalg.norm(A[2, :3]) == pytest.approx(1.0)
        assert np.all(stereo.to_homogeneous(WORLD_UM) @ A[2] > 0)
    X, residual_px = fit.triangulate(uv_real, uv_mirror)
    assert np.abs(X - WORLD_UM).max() < 1e-6 and residual_px.max() < 1e-6
    X2, _ = mirror_model.triangulate(fit, uv_real, uv_mirror)
    assert np.array_equal(X, X2)


def test_four_points_in_general_position_determine_the_model_from_a_given_start():
    # 16 equations for 14 parameters: below the DLT's 6 points, so the start is supplied
    # (here the truth, perturbed by 1e-4 relative per entry).
    rng = np.random.default_rng(11)
    idx = [0, 8, 20, 13]
    uv_real, uv_mirror = observe(WORLD_UM[idx])
    fit = mirror_model.fit_mirror_model(
        WORLD_UM[idx], uv_real, uv_mirror, P0=P_TRUE * (1 + 1e-4 * rng.normal(size=(3, 4))),
        Q0=Q_TRUE * (1 + 1e-4 * rng.normal(size=(3, 4))))
    grid = grid_points_um(AIM_UM, 400.0, 4)
    assert np.abs(stereo.project(fit.Q, grid) - stereo.project(Q_TRUE, grid)).max() < 1e-6
    assert fit.rms_before_px["real"] > 1e-3  # the start was really off


def test_with_noise_the_residual_is_the_noise_and_3d_error_no_worse_than_the_dlt_pair():
    rng = np.random.default_rng(7)
    rms_px, err_dlt_um, err_mirror_um = [], [], []
    for _ in range(20):
        uv_real, uv_mirror = observe(WORLD_UM, rng, SIGMA_PX)
        fit = mirror_model.fit_mirror_model(WORLD_UM, uv_real, uv_mirror)
        assert fit.converged
        # 14 parameters cannot fit better than the DLT pair's 22.
        assert sum(v**2 for v in fit.rms_px.values()) >= sum(
            v**2 for v in fit.rms_before_px.values()) - 1e-12
        assert fit.rms_px["real"] == pytest.approx(stereo.rms(
            stereo.reprojection_errors_px(fit.P, WORLD_UM, uv_real)))
        rms_px += list(fit.rms_px.values())
        err_dlt_um.append(held_out_error_um(dlt_pair(WORLD_UM, uv_real, uv_mirror)))
        err_mirror_um.append(held_out_error_um(fit.triangulate))
    # Euclidean RMS of isotropic noise σ√2, less the 14 of 4N = 108 degrees of freedom fitted.
    expected_px = SIGMA_PX * np.sqrt(2) * np.sqrt(1 - 14 / (4 * len(WORLD_UM)))
    assert stereo.rms(rms_px) == pytest.approx(expected_px, rel=0.1)
    # Measured over 10 × 20 seeds: DLT pair 0.064 µm, mirror model 0.057 µm (ratio 0.87–0.92).
    assert np.mean(err_mirror_um) < 0.97 * np.mean(err_dlt_um)


@pytest.mark.parametrize("idx, max_ratio", [
    # Ratio of mean held-out 3-D errors, mirror model / DLT pair, measured over 10 × 30 seeds:
    # 0.90 (0.87–0.92) for 9 points, 0.79 (0.76–0.85) for 7, 0.52 (0.46–0.58) for 6.
    (VERTICES_AND_CENTRE, 0.95),
    (SEVEN, 0.90),
    ([0, 8, 20, 24, 13, 5], 0.70),  # the DLT's minimum: 12 equations for its 11 unknowns
])
def test_with_few_points_the_mirror_model_beats_the_dlt_pair(idx, max_ratio):
    rng = np.random.default_rng(3)
    world = WORLD_UM[idx]
    err_dlt_um, err_mirror_um = [], []
    for _ in range(30):
        uv_real, uv_mirror = observe(world, rng, SIGMA_PX)
        fit = mirror_model.fit_mirror_model(world, uv_real, uv_mirror)
        err_dlt_um.append(held_out_error_um(dlt_pair(world, uv_real, uv_mirror)))
        err_mirror_um.append(held_out_error_um(fit.triangulate))
    assert np.mean(err_mirror_um) < max_ratio * np.mean(err_dlt_um)


def test_weighting_a_noisier_mirror_view_helps():
    # A defocused mirror view with 3× the centroid noise: weighting each view by its σ lowers
    # the held-out 3-D error (measured 0.112 vs 0.122 µm, ratio 0.88–0.95 over 6 × 20 seeds).
    rng = np.random.default_rng(5)
    plain_um, weighted_um = [], []
    for _ in range(20):
        uv_real, uv_mirror = observe(WORLD_UM, rng, SIGMA_PX, sigma_mirror_px=3 * SIGMA_PX)
        plain = mirror_model.fit_mirror_model(WORLD_UM, uv_real, uv_mirror)
        weighted = mirror_model.fit_mirror_model(WORLD_UM, uv_real, uv_mirror,
                                                 weights=(SIGMA_PX, 3 * SIGMA_PX))
        plain_um.append(held_out_error_um(plain.triangulate))
        weighted_um.append(held_out_error_um(weighted.triangulate))
    assert np.mean(weighted_um) < 0.97 * np.mean(plain_um)
    # Only the ratio of the σ matters.
    again = mirror_model.fit_mirror_model(WORLD_UM, uv_real, uv_mirror,
                                          weights=(10 * SIGMA_PX, 30 * SIGMA_PX))
    assert np.allclose(stereo.project(again.Q, HELD_OUT_UM),
                       stereo.project(weighted.Q, HELD_OUT_UM), atol=1e-6)


# --- radial distortion ------------------------------------------------------------------------

def test_shared_radial_distortion_is_recovered_and_restores_the_3d_accuracy():
    # Paired draws: the same noise with and without distortion, so the 3-D errors compare the
    # models rather than the noise samples.
    k1, rms_px, reference_um, plain_um, radial_um, dlt_um = [], [], [], [], [], []
    for seed in range(10):
        clean = observe(WORLD_UM, np.random.default_rng(seed), SIGMA_PX)
        reference_um.append(held_out_error_um(
            mirror_model.fit_mirror_model(WORLD_UM, *clean).triangulate))
        uv_real, uv_mirror = observe(WORLD_UM, np.random.default_rng(seed), SIGMA_PX,
                                     k1=K1_TRUE)
        plain = mirror_model.fit_mirror_model(WORLD_UM, uv_real, uv_mirror)
        fit = mirror_model.fit_mirror_model(WORLD_UM, uv_real, uv_mirror, radial=1,
                                            centre_px=PP_PX)
        assert fit.converged and fit.n_params == 15 and fit.k[1] == 0
        assert fit.centre_px == PP_PX
        # The distortion shows in the projective model's residual (measured ≥ 0.19 px).
        assert min(plain.rms_px.values()) > 2 * SIGMA_PX * np.sqrt(2)
        k1.append(fit.k[0])
        rms_px += list(fit.rms_px.values())
        plain_um.append(held_out_error_um(plain.triangulate, K1_TRUE))
        radial_um.append(held_out_error_um(fit.triangulate, K1_TRUE))
        dlt_um.append(held_out_error_um(dlt_pair(WORLD_UM, uv_real, uv_mirror), K1_TRUE))
    # With k1 the residual is the noise again: σ√2, less the 15 of 108 degrees of freedom.
    assert stereo.rms(rms_px) == pytest.approx(
        SIGMA_PX * np.sqrt(2) * np.sqrt(1 - 15 / (4 * len(WORLD_UM))), rel=0.1)
    # Measured: k1 = 0.0981 ± 0.0036 (mean within 2 % over 5 × 10 seeds, one fit within 11 %).
    assert np.mean(k1) == pytest.approx(K1_TRUE, rel=0.03)
    assert np.all(np.abs(np.array(k1) / K1_TRUE - 1) < 0.15)
    # Measured (µm): 0.064 without distortion; with it 0.066 (radial=1, ratio 1.01–1.09 over
    # 5 × 10 seeds), 0.55 (radial=0, 9–11×) and 0.23 for the DLT pair, whose 22 parameters
    # absorb part of the distortion separately in each view.
    assert np.mean(radial_um) < 1.2 * np.mean(reference_um)
    assert np.mean(plain_um) > 4 * np.mean(reference_um)
    assert np.mean(radial_um) < 0.5 * np.mean(dlt_um)


def test_two_radial_coefficients_noise_free_are_exact():
    uv_real, uv_mirror = observe(WORLD_UM, k1=K1_TRUE)
    fit = mirror_model.fit_mirror_model(WORLD_UM, uv_real, uv_mirror, radial=2, centre_px=PP_PX)
    assert fit.n_params == 16
    assert fit.k == pytest.approx([K1_TRUE, 0.0], abs=1e-6)
    assert max(fit.rms_px.values()) < 1e-6
    assert held_out_error_um(fit.triangulate, K1_TRUE) < 1e-5


def test_default_distortion_centre_from_a_narrow_field_dlt_is_refused():
    # Through a 2° field the DLT's principal point is thousands of px off: refuse it as
    # distortion centre rather than fit a meaningless k.
    uv_real, uv_mirror = observe(WORLD_UM, np.random.default_rng(2), SIGMA_PX, k1=K1_TRUE)
    with pytest.raises(stereo.GeometryError, match="centre_px"):
        mirror_model.fit_mirror_model(WORLD_UM, uv_real, uv_mirror, radial=1)
    # Without distortion the centre is unused, so the default is fine.
    fit = mirror_model.fit_mirror_model(WORLD_UM, uv_real, uv_mirror)
    assert fit.centre_px == pytest.approx(refinement.principal_point_px(
        stereo.dlt_projection(WORLD_UM, uv_real)))


# --- degenerate input -------------------------------------------------------------------------

def test_degenerate_inputs_raise_geometry_error_saying_why():
    uv_real, uv_mirror = observe(WORLD_UM)
    fit = mirror_model.fit_mirror_model
    with pytest.raises(stereo.GeometryError, match="at least 4 points"):
        fit(WORLD_UM[:3], uv_real[:3], uv_mirror[:3], P0=P_TRUE, Q0=Q_TRUE)
    with pytest.raises(stereo.GeometryError, match="at least 5 points"):
        fit(WORLD_UM[:4], uv_real[:4], uv_mirror[:4], P0=P_TRUE, Q0=Q_TRUE, radial=2,
            centre_px=PP_PX)
    with pytest.raises(stereo.GeometryError, match="the DLT needs at least 6"):
        fit(WORLD_UM[:5], uv_real[:5], uv_mirror[:5])  # no start given: the DLT's minimum
    face = WORLD_UM[:, 2] == -200.0  # one cube face: 9 coplanar targets
    with pytest.raises(stereo.GeometryError, match="coplanar"):
        fit(WORLD_UM[face], uv_real[face], uv_mirror[face])
    # Even from a good start, a plane of targets and its mirror image leave a family of
    # solutions (measured: zero residual with the mirror view 20 px off elsewhere).
    with pytest.raises(stereo.GeometryError, match="do not determine"):
        fit(WORLD_UM[face], uv_real[face], uv_mirror[face], P0=P_TRUE * 1.0001, Q0=Q_TRUE)
    line = WORLD_UM[[0, 13, 26]]
    line = np.vstack([line, (line[0] + line[1]) / 2, (line[1] + line[2]) / 2])
    with pytest.raises(stereo.GeometryError, match="do not determine"):
        fit(line, stereo.project(P_TRUE, line), stereo.project(Q_TRUE, line), P0=P_TRUE,
            Q0=Q_TRUE)
    bad = uv_mirror.copy()
    bad[4] = np.nan
    with pytest.raises(stereo.GeometryError, match=r"\[4\] are not finite"):
        fit(WORLD_UM, uv_real, bad)
    with pytest.raises(stereo.GeometryError, match="mirror-view image points"):
        fit(WORLD_UM, uv_real, uv_mirror[:-1])
    with pytest.raises(ValueError, match="radial"):
        fit(WORLD_UM, uv_real, uv_mirror, radial=3)
    with pytest.raises(ValueError, match="weights"):
        fit(WORLD_UM, uv_real, uv_mirror, weights=(0.05, 0.0))


def test_a_fit_converges_in_few_evaluations():
    # A runaway fit shows as many residual evaluations (measured: 30 ms per fit with k1).
    uv_real, uv_mirror = observe(WORLD_UM, np.random.default_rng(0), SIGMA_PX, k1=K1_TRUE)
    fit = mirror_model.fit_mirror_model(WORLD_UM, uv_real, uv_mirror, radial=1, centre_px=PP_PX)
    assert fit.converged and fit.evaluations < 500
