"""DLT, triangulation and velocity on known geometry."""

import numpy as np
import pytest

from dropwatch.geometry import stereo as geometry
from dropwatch.geometry.calibration import cube_points_um, grid_points_um

from helpers import look_at_camera


@pytest.fixture
def stereo():
    P = look_at_camera((0, -50_000, 0), (0, 0, 0))
    Q = look_at_camera((-50_000, 800, 30), (0, 0, 0), pp=(480, 240))
    return P, Q


def same_projection(A, B):
    A = A / np.linalg.norm(A)
    B = B / np.linalg.norm(B)
    return min(np.abs(A - B).max(), np.abs(A + B).max())


def test_dlt_recovers_known_projection_exactly_from_noise_free_points(stereo):
    P, _ = stereo
    world = cube_points_um((10.0, -20.0, 5.0), 400.0)
    est = geometry.dlt_projection(world, geometry.project(P, world))
    assert same_projection(est, P) < 1e-9
    grid = grid_points_um((0, 0, 0), 400, 4)
    assert np.abs(geometry.project(est, grid) - geometry.project(P, grid)).max() < 1e-6


def test_dlt_with_pixel_noise_reprojects_within_the_noise(stereo):
    P, _ = stereo
    rng = np.random.default_rng(3)
    world = cube_points_um((0, 0, 0), 400.0)
    uv = geometry.project(P, world) + rng.normal(0, 0.05, (27, 2))
    est = geometry.dlt_projection(world, uv)
    rms = geometry.rms(geometry.reprojection_errors_px(est, world, uv))
    assert 0.01 < rms < 0.07


def test_normalisation_matters_for_stage_coordinates_far_from_origin(stereo):
    # Stage coordinates of 100 mm with a 400 µm cube: the unnormalised DLT is ill-conditioned.
    P, _ = stereo
    offset = np.array([100_000.0, 50_000.0, 20_000.0])
    shift = np.hstack([np.eye(3), -offset[:, None]])
    P_far = P @ np.vstack([shift, [0, 0, 0, 1]])
    world = cube_points_um(offset, 400.0)
    est = geometry.dlt_projection(world, geometry.project(P_far, world))
    assert same_projection(est, P_far) < 1e-8


@pytest.mark.parametrize("case, world, message", [
    ("five points", cube_points_um((0, 0, 0), 400)[:5], "at least 6"),
    ("coplanar", np.c_[np.random.default_rng(0).uniform(-200, 200, (12, 2)), np.zeros(12)],
     "coplanar"),
    ("collinear", np.outer(np.arange(10.0), [1.0, 2.0, 3.0]), "coplanar"),
    ("nan", np.where(np.arange(81).reshape(27, 3) == 40, np.nan, cube_points_um((0, 0, 0), 400)),
     "not finite"),
])
def test_dlt_rejects_degenerate_point_sets(stereo, case, world, message):
    P, _ = stereo
    uv = geometry.project(P, np.nan_to_num(world))
    with pytest.raises(geometry.GeometryError, match=message):
        geometry.dlt_projection(world, uv)


def test_triangulation_recovers_points_and_reports_residual(stereo):
    P, Q = stereo
    world = grid_points_um((5, -3, 2), 400, 5)
    X, residual = geometry.triangulate(P, Q, geometry.project(P, world), geometry.project(Q, world))
    assert np.abs(X - world).max() < 1e-6
    assert residual.max() < 1e-6
    # Views that disagree by 2 px in one coordinate: a residual near the disagreement.
    uv_b = geometry.project(Q, world) + np.array([0.0, 2.0])
    _, residual = geometry.triangulate(P, Q, geometry.project(P, world), uv_b)
    assert np.all((residual > 0.5) & (residual < 2.0))


def test_triangulation_of_a_batch_matches_one_by_one_and_propagates_nan(stereo):
    P, Q = stereo
    world = grid_points_um((0, 0, 0), 300, 3)
    uv_a, uv_b = geometry.project(P, world), geometry.project(Q, world)
    uv_a[4] = np.nan
    X, _ = geometry.triangulate(P, Q, uv_a, uv_b)
    assert np.isnan(X[4]).all()
    for i in (0, 13, 26):
        Xi, _ = geometry.triangulate(P, Q, uv_a[i], uv_b[i])
        assert np.allclose(Xi, X[i])


def test_velocity_from_two_delays():
    v = geometry.velocity_m_s([0, 0, -400], [3, -1.5, -700], 400, 700)
    assert np.allclose(v, [0.01, -0.005, -1.0])  # 300 µm in 300 µs is 1 m/s
    with pytest.raises(geometry.GeometryError, match="equal"):
        geometry.velocity_m_s([0, 0, 0], [1, 1, 1], 400, 400)


def test_resolution_of_a_2p5_um_per_px_camera(stereo):
    P, Q = stereo
    res = geometry.resolution_um_per_px(P, Q, np.zeros(3))
    # Each lateral axis is seen at 20000 px / 50 mm by one view; Z by both views (√2 better).
    assert np.allclose(res, [2.5, 2.5, 2.5 / np.sqrt(2)], rtol=0.03)


def test_weighting_the_noisier_view_less_lowers_the_scatter(stereo):
    P, Q = stereo
    rng = np.random.default_rng(7)
    X = np.zeros((4000, 3))
    sigma_a, sigma_b = 0.002, 0.006  # px: a sharp direct view, a blurred mirror view
    uv_a = geometry.project(P, X) + rng.normal(0, sigma_a, (4000, 2))
    uv_b = geometry.project(Q, X) + rng.normal(0, sigma_b, (4000, 2))
    plain, _ = geometry.StereoPair(P, Q).triangulate(uv_a, uv_b)
    weighted, _ = geometry.StereoPair(P, Q, (sigma_a, sigma_b)).triangulate(uv_a, uv_b)
    # Z is seen by both views' v: weighting by precision helps there, and never hurts elsewhere.
    assert weighted[:, 2].std() < 0.8 * plain[:, 2].std()
    assert np.all(weighted.std(axis=0) <= plain.std(axis=0) * 1.02)
    # Equal weights are the paper's Eq. 10 exactly.
    same, _ = geometry.StereoPair(P, Q, (3.0, 3.0)).triangulate(uv_a, uv_b)
    assert np.allclose(same, plain, atol=1e-9)
    with pytest.raises(geometry.GeometryError, match="positive"):
        geometry.StereoPair(P, Q, (0.0, 1.0))
