"""Calibration models (dlt, refined, mirror) with a lens and view weights: the fit, the pair that
triangulates through them, and the file."""

import numpy as np
import pytest
import yaml

from dropwatch.geometry import refinement, stereo
from dropwatch.geometry.calibration import (CalibrationError, cube_points_um, fit_calibration,
                                            load_calibration, save_calibration)

from helpers import look_at_camera

P = look_at_camera((0, -50_000, 0), (0, 0, 0))
Q = look_at_camera((-50_000, 800, 30), (0, 0, 0), pp=(480, 240))
CENTRE_PX = (320.0, 240.0)  # the lens axis; one lens images both views
K1 = 0.5  # the cube spans ±160 px: up to ≈2 px of radial shift at its corners


def observe(world, k1=K1, sigma_px=0.02, seed=0):
    rng = np.random.default_rng(seed)
    out = []
    for M in (P, Q):
        uv = refinement.distort_px(stereo.project(M, world), (k1,), CENTRE_PX)
        out.append(uv + rng.normal(0, sigma_px, uv.shape))
    return out


def held_out_error_um(cal):
    rng = np.random.default_rng(7)
    world = rng.uniform(-180, 180, (200, 3))
    uv_a, uv_b = observe(world, sigma_px=0.0)
    X, _ = cal.pair().triangulate(uv_a, uv_b)
    return float(np.linalg.norm(X - world, axis=1).mean())


def test_refined_model_with_a_lens_removes_the_distortion_that_dlt_cannot():
    world = cube_points_um((0, 0, 0), 400)
    uv_a, uv_b = observe(world)
    dlt = fit_calibration(world, uv_a, uv_b)
    lensed = fit_calibration(world, uv_a, uv_b, model="refined", radial_terms=1,
                             distortion_centre_px=CENTRE_PX)
    assert dlt.model == "dlt" and not dlt.lens
    assert lensed.model == "refined" and set(lensed.lens) == {"real", "mirror"}
    # The lens model's reprojection RMS is the pixel noise; the DLT's holds the distortion.
    assert max(lensed.rms_px.values()) < 0.03 < min(dlt.rms_px.values())
    assert held_out_error_um(lensed) < 0.5 * held_out_error_um(dlt)
    assert "model refined, 1-term lens" in lensed.summary()


def test_view_weights_are_kept_and_used_by_the_pair():
    world = cube_points_um((0, 0, 0), 400)
    uv_a, uv_b = observe(world, k1=0.0)
    cal = fit_calibration(world, uv_a, uv_b, view_sigma_px={"real": 0.003, "mirror": 0.009},
                          measured_sigma_px={"source": "detector", "real": 0.003,
                                             "mirror": 0.009})
    assert cal.view_sigma_px == {"real": 0.003, "mirror": 0.009}
    # A pixel of error in the mirror view moves the weighted solution less than the equal one.
    X0, _ = cal.pair().triangulate(uv_a[0], uv_b[0])
    shift = np.array([0.0, 1.0])  # v: the image of Z, which both views see
    Xw, _ = cal.pair().triangulate(uv_a[0], uv_b[0] + shift)
    Xe, _ = cal.pair(weighted=False).triangulate(uv_a[0], uv_b[0] + shift)
    assert np.linalg.norm(Xw - X0) < 0.5 * np.linalg.norm(Xe - X0)
    assert "views weighted 0.0030/0.0090 px" in cal.summary()


def test_file_round_trip_keeps_model_lens_and_weights(tmp_path):
    world = cube_points_um((0, 0, 0), 400)
    uv_a, uv_b = observe(world)
    cal = fit_calibration(world, uv_a, uv_b, model="refined", radial_terms=1,
                          distortion_centre_px=CENTRE_PX, view_sigma_px={"real": 0.003, "mirror": 0.009},
                          measured_sigma_px={"source": "scatter", "real": np.float64(0.003)})
    path = tmp_path / "cal.yaml"
    save_calibration(cal, path)
    back = load_calibration(path)
    assert back.model == "refined" and back.lens == cal.lens
    assert back.view_sigma_px == cal.view_sigma_px
    assert back.measured_sigma_px == {"source": "scatter", "real": 0.003}
    uv_a2, uv_b2 = observe(world[:5], sigma_px=0.0)
    assert np.array_equal(back.pair().triangulate(uv_a2, uv_b2)[0],
                          cal.pair().triangulate(uv_a2, uv_b2)[0])


def test_a_version_1_file_still_loads_as_an_unweighted_dlt(tmp_path):
    world = cube_points_um((0, 0, 0), 400)
    uv_a, uv_b = observe(world, k1=0.0)
    path = tmp_path / "old.yaml"
    save_calibration(fit_calibration(world, uv_a, uv_b), path)
    doc = yaml.safe_load(path.read_text())
    for key in ("model", "lens", "view_sigma_px", "measured_sigma_px", "mirror_plane"):
        del doc[key]
    doc["dropwatch_calibration"] = 1
    path.write_text(yaml.safe_dump(doc))
    back = load_calibration(path)
    assert back.model == "dlt" and not back.lens and back.view_sigma_px is None


def test_an_unknown_model_is_a_calibration_error():
    world = cube_points_um((0, 0, 0), 400)
    uv_a, uv_b = observe(world, k1=0.0)
    with pytest.raises(CalibrationError, match="unknown calibration model 'bundle'; valid "
                                               "choices: dlt, refined, mirror"):
        fit_calibration(world, uv_a, uv_b, model="bundle")


def test_one_droplet_at_a_time_gives_what_the_batch_gives():
    world = cube_points_um((0, 0, 0), 400)
    uv_a, uv_b = observe(world)
    cal = fit_calibration(world, uv_a, uv_b, model="refined", radial_terms=2,
                          distortion_centre_px=CENTRE_PX,
                          view_sigma_px={"real": 0.003, "mirror": 0.009})
    pair = cal.pair()
    X, res = pair.triangulate(uv_a, uv_b)  # compiled (dropwatch.geometry.compiled_triangulation)
    # …as numpy does it: undistort (refine.undistort_px), then geometry.StereoPair's Eq. 10
    X_np, res_np = pair.stereo.triangulate(pair.ideal_px("real", uv_a), pair.ideal_px("mirror", uv_b))
    assert np.allclose(X, X_np, rtol=0, atol=1e-9) and np.allclose(res, res_np, rtol=0, atol=1e-9)
    for i in range(len(world)):
        Xi, ri = pair.triangulate(tuple(uv_a[i]), uv_b[i])
        assert np.allclose(Xi, X[i], rtol=0, atol=1e-9) and ri == pytest.approx(res[i], abs=1e-9)
        # the loop's compiled path (dropwatch.geometry.compiled_triangulation), on plain floats
        *xyz, r1 = pair.triangulate_one(*map(float, uv_a[i]), *map(float, uv_b[i]))
        assert np.allclose(xyz, X[i], rtol=0, atol=1e-9) and r1 == pytest.approx(res[i], abs=1e-9)
    nan, r = pair.triangulate((np.nan, 1.0), uv_b[0])
    assert np.isnan(nan).all() and np.isnan(r)
    assert all(np.isnan(pair.triangulate_one(np.nan, 1.0, *map(float, uv_b[0]))))
