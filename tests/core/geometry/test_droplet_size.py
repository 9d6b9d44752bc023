"""Droplet size geometry (issue 16): each view's local scale at the droplet from the calibration,
and the volume of the solid the two silhouettes span, with its standard error."""

import math

import numpy as np
import pytest

from dropwatch.geometry import droplet_size as ds
from dropwatch.geometry import stereo
from dropwatch.geometry.calibration import Lens, cube_points_um, fit_calibration
from dropwatch_plugins.sim.optics import design_rig

AIM_UM = (0.0, 0.0, -550.0)


def sim_rig(distortion_corner_px=0.0):
    """The sim camera's default optics (plugins/sim/settings.py), views centred left and right."""
    return design_rig(width_px=640, height_px=480, um_per_px=2.5, working_distance_um=50000.0,
                      aperture_um=1900.0, aim_um=AIM_UM, real_target_px=(159.5, 239.5),
                      mirror_target_px=(479.5, 239.5), mirror_yaw_error_deg=0.2,
                      mirror_tilt_deg=0.3, camera_roll_deg=0.15,
                      distortion_corner_px=distortion_corner_px)


def sim_calibration(rig, **fit):
    """The calibration the sim rig's procedure would make: the 400 µm cube of targets about the
    aim, imaged exactly (lens included)."""
    world = cube_points_um(AIM_UM, 400.0)
    return fit_calibration(world, rig.image_px("real", world), rig.image_px("mirror", world),
                           **fit)


# across the calibrated volume: centre, corners of the cube at both depths
FIELD_UM = [AIM_UM, (200.0, 200.0, -350.0), (-200.0, -200.0, -750.0), (200.0, -200.0, -750.0),
            (-200.0, 200.0, -350.0)]
VIEWS = ("real", "mirror")


def ellipsoid_widths(h_um, axis_um, height_um):
    """Silhouette width (µm) at height h of an ellipsoid of the given axis and height
    (diameters), centred at h = 0."""
    c = height_um / 2.0
    return axis_um * np.sqrt(np.clip(1.0 - (np.asarray(h_um) / c) ** 2, 0.0, None))


def midpoint_rows(height_um, n):
    """n rows exactly spanning the droplet's height, one sample at each row's centre."""
    dh = height_um / n
    return -height_um / 2.0 + (np.arange(n) + 0.5) * dh


# --- local scale ----------------------------------------------------------------------------

@pytest.mark.parametrize("view", VIEWS)
@pytest.mark.parametrize("X_um", FIELD_UM)
def test_local_scale_is_the_sim_rigs_um_per_px_at_the_droplets_depth(view, X_um):
    # The sim renders a droplet of diameter D as a disk of D·f/depth px. The Jacobian scale is
    # for displacements perpendicular to the ray, which differs from that by the field angle²
    # (≤ 3e-4 here), so 5e-4 bounds it: ten times inside the 0.5 % the volume budget allows.
    rig = sim_rig()
    true_um_per_px = 1.0 / rig.scale_px_per_um(view, X_um)
    M = rig.projection_matrices()[view]
    scale = ds.local_scale(M, X_um, front_um=AIM_UM)
    assert scale.u_um_per_px == pytest.approx(true_um_per_px, rel=5e-4)
    assert scale.v_um_per_px == pytest.approx(true_um_per_px, rel=5e-4)
    C = rig.camera(view).C
    assert scale.distance_um == pytest.approx(float(np.linalg.norm(np.asarray(X_um) - C)),
                                              rel=1e-9)


def test_the_mirror_views_scale_differs_from_the_real_views_by_its_longer_path():
    # Why a local scale: one µm/px for both views would be wrong by 1.6 % in the mirror view.
    scales = ds.calibration_scales(sim_calibration(sim_rig()), AIM_UM)
    ratio = scales["mirror"].u_um_per_px / scales["real"].u_um_per_px
    rig = sim_rig()
    assert ratio == pytest.approx(rig.depth_um("mirror", AIM_UM) / rig.depth_um("real", AIM_UM),
                                  rel=5e-4)
    assert ratio > 1.01


@pytest.mark.parametrize("X_um", FIELD_UM)
def test_calibration_scales_equal_the_scale_of_the_true_projections(X_um):
    # A DLT of exact projections is the true P up to its scale factor, which the scale ignores.
    rig = sim_rig()
    scales = ds.calibration_scales(sim_calibration(rig), X_um)
    for view in VIEWS:
        truth = ds.local_scale(rig.projection_matrices()[view], X_um, front_um=AIM_UM)
        assert scales[view].u_um_per_px == pytest.approx(truth.u_um_per_px, rel=1e-6)
        assert scales[view].v_um_per_px == pytest.approx(truth.v_um_per_px, rel=1e-6)


def sim_scale_through_lens(rig, view, X_um, step_um=0.05):
    """The sim optics' own scale at X: the gradient of its observed u and v (distort∘project) by
    central differences (0.05 µm is 0.02 px: truncation ~step² of the 50 mm depth, far below
    rounding), restricted to the plane perpendicular to the ray from the camera centre."""
    X = np.asarray(X_um, dtype=float)
    grad = np.array([(rig.image_px(view, X + step_um * e) - rig.image_px(view, X - step_um * e))
                     / (2 * step_um) for e in np.eye(3)]).T
    ray = (X - rig.camera(view).C) / np.linalg.norm(X - rig.camera(view).C)
    grad = grad - np.outer(grad @ ray, ray)
    return 1.0 / np.linalg.norm(grad, axis=1)


@pytest.mark.parametrize("X_um", FIELD_UM)
def test_local_scale_includes_the_lens_distortion_of_a_refined_calibration(X_um):
    # 2 px of radial distortion at the frame corner (the realistic sim rig's), refined with one
    # radial term about the frame centre, as the calibration procedure does. Leaving the lens
    # out would be wrong by up to 0.57 % at the cube's corners; with it they agree to 1e-11.
    rig = sim_rig(distortion_corner_px=2.0)
    cal = sim_calibration(rig, model="refined", radial_terms=1,
                          distortion_centre_px=(319.5, 239.5))
    scales = ds.calibration_scales(cal, X_um)
    for view in VIEWS:
        u_true, v_true = sim_scale_through_lens(rig, view, X_um)
        assert scales[view].u_um_per_px == pytest.approx(u_true, rel=1e-6)
        assert scales[view].v_um_per_px == pytest.approx(v_true, rel=1e-6)


def test_the_lens_jacobian_is_the_derivative_of_the_lens():
    lens = Lens((0.031, -0.004), (319.5, 239.5))
    uv = np.array([30.0, 450.0])
    step = 1e-3  # px: truncation ~step²·k/scale² ≈ 1e-14, rounding ~1e-16/1e-3 ≈ 1e-13
    numeric = np.array([(lens.distort(uv + step * e) - lens.distort(uv - step * e)) / (2 * step)
                        for e in np.eye(2)]).T
    np.testing.assert_allclose(ds.distortion_jacobian(uv, lens), numeric, atol=1e-9)


def test_the_camera_centre_is_the_null_vector_of_the_projection():
    rig = sim_rig()
    for view in VIEWS:
        c = ds.camera_centre_h(rig.projection_matrices()[view])
        np.testing.assert_allclose(c[:3] / c[3], rig.camera(view).C, atol=1e-6)


@pytest.mark.parametrize("view", VIEWS)
def test_a_point_at_or_behind_the_camera_centre_is_refused(view):
    # The mirror view's camera is reflected (det < 0): "behind" must not follow P's sign.
    rig = sim_rig()
    M = rig.projection_matrices()[view]
    C = rig.camera(view).C
    behind = C + (C - np.asarray(AIM_UM))
    for X in (C, behind, C + 1e-3 * (C - np.asarray(AIM_UM))):
        with pytest.raises(ValueError, match="at or behind the view's camera centre"):
            ds.local_scale(M, X, front_um=AIM_UM)
    with pytest.raises(ValueError, match="at or behind"):
        ds.local_scale(-M, behind, front_um=AIM_UM)  # P's overall sign is arbitrary
    assert ds.local_scale(-M, AIM_UM, front_um=AIM_UM).u_um_per_px > 0


@pytest.mark.parametrize("bad", [dict(X_um=(0.0, math.nan, -550.0)),
                                 dict(X_um=(0.0, -550.0)),
                                 dict(front_um=(math.inf, 0.0, 0.0))])
def test_a_non_finite_or_misshapen_point_is_refused(bad):
    args = dict(X_um=AIM_UM, front_um=AIM_UM) | bad
    with pytest.raises(ValueError, match="X_um|front_um"):
        ds.local_scale(sim_rig().projection_matrices()["real"], args["X_um"],
                       front_um=args["front_um"])


def test_a_non_finite_projection_is_refused():
    P = sim_rig().projection_matrices()["real"].copy()
    P[1, 2] = math.nan
    with pytest.raises(ValueError, match="non-finite"):
        ds.local_scale(P, AIM_UM, front_um=AIM_UM)


# --- volume ---------------------------------------------------------------------------------

ELLIPSOIDS = [  # (real-view width, mirror-view width, height), µm, diameters
    pytest.param(50.0, 50.0, 50.0, id="sphere_50um"),
    pytest.param(50.0, 50.0, 65.0, id="spheroid_50x50x65um"),
    pytest.param(50.0, 40.0, 65.0, id="triaxial_50x40x65um"),
]


def exact_volume_pl(a_um, b_um, c_um):
    return math.pi / 6.0 * a_um * b_um * c_um / 1000.0


def test_a_50um_sphere_is_65_45_pl():
    h = midpoint_rows(50.0, 50)
    w = ellipsoid_widths(h, 50.0, 50.0)
    est = ds.droplet_volume(h, w, h, w, width_sigma_um=0.0)
    assert est.volume_pl == pytest.approx(65.45, abs=0.02)  # rows' error: 1/(2·50²) = 2e-4
    assert est.diameter_um == pytest.approx(50.0, rel=1e-4)
    assert est.method == "two_views"


@pytest.mark.parametrize("a_um,b_um,c_um", ELLIPSOIDS)
@pytest.mark.parametrize("rows", [10, 25, 100])
def test_an_aligned_ellipsoids_volume_is_exact_but_for_the_rows(a_um, b_um, c_um, rows):
    # Rows spanning the droplet: the slab sum is the midpoint rule of a quadratic, whose
    # relative error is exactly +1/(2N²) for any aligned ellipsoid.
    h = midpoint_rows(c_um, rows)
    est = ds.droplet_volume(h, ellipsoid_widths(h, a_um, c_um), h,
                            ellipsoid_widths(h, b_um, c_um), width_sigma_um=0.0)
    exact = exact_volume_pl(a_um, b_um, c_um)
    assert est.volume_pl / exact - 1.0 == pytest.approx(1.0 / (2 * rows**2), rel=1e-6)
    assert est.diameter_um == pytest.approx((a_um * b_um * c_um) ** (1 / 3),
                                            rel=1.0 / (6 * rows**2) + 1e-9)


@pytest.mark.parametrize("a_um,b_um,c_um", ELLIPSOIDS)
@pytest.mark.parametrize("phase_real,phase_mirror", [(0.0, 0.81), (0.37, 0.81), (0.9, 0.2)])
def test_volume_converges_as_one_over_rows_squared_on_unaligned_rows(
        a_um, b_um, c_um, phase_real, phase_mirror):
    # Each view sampled on its own rows, offset from the tips and from each other, beyond the
    # droplet (widths 0 there): the mirror is resampled onto the real rows. Measured:
    # |error|·N² ≤ 1.5 from 10 to 320 rows, halving the row pitch cuts it 4× (±12 %).
    exact = exact_volume_pl(a_um, b_um, c_um)
    errors = []
    for rows in (10, 20, 40, 80, 160, 320):
        dh = c_um / rows
        h_r = np.arange(-c_um / 2 - phase_real * dh, c_um / 2 + dh, dh)
        h_m = np.arange(-c_um / 2 - phase_mirror * dh, c_um / 2 + dh, dh)
        est = ds.droplet_volume(h_r, ellipsoid_widths(h_r, a_um, c_um), h_m,
                                ellipsoid_widths(h_m, b_um, c_um), width_sigma_um=0.0)
        errors.append(est.volume_pl / exact - 1.0)
        assert abs(errors[-1]) <= 1.5 / rows**2
    ratios = np.array(errors[:-1]) / np.array(errors[1:])
    assert np.all((ratios > 3.5) & (ratios < 4.5)), ratios


def test_one_view_falls_back_to_the_solid_of_revolution_and_says_so():
    h = midpoint_rows(50.0, 40)
    w = ellipsoid_widths(h, 50.0, 50.0)
    two = ds.droplet_volume(h, w, h, w, width_sigma_um=0.3)
    one = ds.droplet_volume(h, w, width_sigma_um=0.3)
    assert one.method == "revolution"
    assert one.volume_pl == pytest.approx(two.volume_pl, rel=1e-12)  # a round droplet
    assert one.diameter_um == pytest.approx(two.diameter_um, rel=1e-12)
    # one view's widths count twice (w²): the same σ gives √2 times the two views' error
    assert one.volume_se_pl == pytest.approx(math.sqrt(2.0) * two.volume_se_pl, rel=1e-12)


def test_a_spheroid_seen_by_one_view_is_the_revolution_of_that_view():
    h = midpoint_rows(65.0, 200)
    one = ds.droplet_volume(h, ellipsoid_widths(h, 40.0, 65.0), width_sigma_um=0.0)
    assert one.volume_pl == pytest.approx(exact_volume_pl(40.0, 40.0, 65.0), rel=2e-5)


def test_the_standard_error_scales_with_the_width_uncertainty():
    h = midpoint_rows(65.0, 26)
    w_r, w_m = ellipsoid_widths(h, 50.0, 65.0), ellipsoid_widths(h + 0.7, 42.0, 65.0)
    se = [ds.droplet_volume(h, w_r, h + 0.7, w_m, width_sigma_um=s).volume_se_pl
          for s in (0.0, 0.25, 0.5, 1.0)]
    assert se[0] == 0.0
    assert se[2] == pytest.approx(2 * se[1], rel=1e-12)
    assert se[3] == pytest.approx(4 * se[1], rel=1e-12)
    # the views' errors are independent: variances add
    real_only = ds.droplet_volume(h, w_r, h + 0.7, w_m, width_sigma_um=(0.5, 0.0)).volume_se_pl
    mirror_only = ds.droplet_volume(h, w_r, h + 0.7, w_m, width_sigma_um=(0.0, 0.5)).volume_se_pl
    assert math.hypot(real_only, mirror_only) == pytest.approx(se[2], rel=1e-12)


@pytest.mark.parametrize("mirror", [True, False], ids=["two_views", "revolution"])
def test_the_standard_error_is_the_scatter_of_widths_with_that_error(mirror):
    # Monte Carlo of the model: every width independently off by N(0, σ).
    rng = np.random.default_rng(16)
    sigma_um = 0.5
    h_r, h_m = midpoint_rows(65.0, 26), midpoint_rows(65.0, 24)  # resampled: rows differ
    w_r, w_m = ellipsoid_widths(h_r, 50.0, 65.0), ellipsoid_widths(h_m, 42.0, 65.0)
    mirror_args = (h_m, w_m) if mirror else ()
    predicted = ds.droplet_volume(h_r, w_r, *mirror_args, width_sigma_um=sigma_um).volume_se_pl
    draws = []
    for _ in range(4000):
        noisy_m = (h_m, w_m + rng.normal(0, sigma_um, w_m.size)) if mirror else ()
        draws.append(ds.droplet_volume(h_r, w_r + rng.normal(0, sigma_um, w_r.size), *noisy_m,
                                       width_sigma_um=sigma_um).volume_pl)
    # 4000 draws: the sample σ is within 3·(1/√(2·4000)) = 3.4 % of the true one
    assert np.std(draws) == pytest.approx(predicted, rel=0.034)


def test_widths_of_zero_outside_the_silhouette_add_nothing():
    h = midpoint_rows(50.0, 20)
    w = ellipsoid_widths(h, 50.0, 50.0)
    dh = h[1] - h[0]
    padded_h = np.concatenate([h[0] - dh * np.arange(5, 0, -1), h, h[-1] + dh * np.arange(1, 6)])
    padded_w = np.concatenate([np.zeros(5), w, np.zeros(5)])
    base = ds.droplet_volume(h, w, h, w, width_sigma_um=0.2)
    padded = ds.droplet_volume(padded_h, padded_w, h, w, width_sigma_um=0.2)
    assert padded.volume_pl == pytest.approx(base.volume_pl, rel=1e-12)
    assert padded.volume_se_pl == pytest.approx(base.volume_se_pl, rel=1e-12)


GOOD_H = [0.0, 1.0, 2.0, 3.0]
GOOD_W = [0.0, 10.0, 10.0, 0.0]


@pytest.mark.parametrize("args,message", [
    (dict(heights_real_um=[0.0, math.nan, 2.0, 3.0]), r"real view: heights_um\[1\] = nan"),
    (dict(widths_real_um=[0.0, math.inf, 1.0, 0.0]), r"real view: widths_um\[1\] = inf"),
    (dict(widths_mirror_um=[0.0, -1.0, 1.0, 0.0]), r"mirror view: widths_um\[1\] = -1.0 is "
                                                   "negative"),
    (dict(heights_real_um=[0.0], widths_real_um=[1.0]), "real view: 1 height"),
    (dict(heights_mirror_um=[0.0, 2.0, 1.0, 3.0]), r"mirror view: heights_um must increase; "
                                                   r"heights_um\[2\] = 1.0 follows 2.0"),
    (dict(heights_real_um=[0.0, 1.0, 1.0, 3.0]), "real view: heights_um must increase"),
    (dict(widths_real_um=[0.0, 1.0]), "must be 1-D of one length"),
    (dict(widths_mirror_um=None), "give both heights_um and widths_um"),
    (dict(width_sigma_um=-0.1), "width_sigma_um"),
    (dict(width_sigma_um=math.nan), "width_sigma_um"),
])
def test_bad_silhouette_input_is_refused_naming_it(args, message):
    kwargs = dict(heights_real_um=GOOD_H, widths_real_um=GOOD_W, heights_mirror_um=GOOD_H,
                  widths_mirror_um=GOOD_W, width_sigma_um=0.1) | args
    sigma = kwargs.pop("width_sigma_um")
    with pytest.raises(ValueError, match=message):
        ds.droplet_volume(**kwargs, width_sigma_um=sigma)


def test_exact_projections_give_the_same_scale_as_stereo_project():
    # local_scale's Jacobian is that of stereo.project (the calibration's pinhole part)
    P = sim_rig().projection_matrices()["mirror"]
    X = np.array([120.0, -80.0, -600.0])
    step = 0.05
    grad = np.array([(stereo.project(P, X + step * e) - stereo.project(P, X - step * e))
                     / (2 * step) for e in np.eye(3)]).T
    scale = ds.local_scale(P, X, front_um=AIM_UM)
    np.testing.assert_allclose([scale.u_um_per_px, scale.v_um_per_px],
                               1.0 / np.linalg.norm(grad, axis=1), rtol=1e-7)
