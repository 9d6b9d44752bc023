"""Calibration fit, residuals, the file, and the rig check."""

import numpy as np
import pytest

from dropwatch.geometry import stereo
from dropwatch.geometry.calibration import (CalibrationError, check_rig, cube_points_um,
                                            fit_calibration, load_calibration, save_calibration)

from helpers import look_at_camera

P = look_at_camera((0, -50_000, 0), (0, 0, 0))
Q = look_at_camera((-50_000, 800, 30), (0, 0, 0), pp=(480, 240))


def noisy_cal(sigma_px=0.05, seed=0):
    rng = np.random.default_rng(seed)
    world = cube_points_um((0, 0, 0), 400)
    uv_a = stereo.project(P, world) + rng.normal(0, sigma_px, (27, 2))
    uv_b = stereo.project(Q, world) + rng.normal(0, sigma_px, (27, 2))
    return fit_calibration(world, uv_a, uv_b, rig_name="bench", rig_fingerprint="abc",
                           delay_us=400.0, config={"rig": {"name": "bench"}})


def test_cube_has_the_27_paper_points():
    pts = cube_points_um((10, 20, 30), 400)
    assert pts.shape == (27, 3) and len(np.unique(pts, axis=0)) == 27
    assert np.allclose(pts.mean(axis=0), [10, 20, 30])
    assert np.allclose(pts.min(axis=0), [-190, -180, -170])


def test_residuals_reflect_the_pixel_noise():
    cal = noisy_cal(0.05)
    assert 0.02 < cal.rms_px["real"] < 0.07 and 0.02 < cal.rms_px["mirror"] < 0.07
    # 0.05 px at 2.5 µm/px: 3-D residuals of a fraction of a micrometre.
    assert 0.02 < cal.mean_error_3d_um < 0.5
    assert "27 points" in cal.summary()


def test_file_round_trip_keeps_matrices_exactly(tmp_path):
    cal = noisy_cal()
    path = tmp_path / "cal" / "rig.yaml"
    save_calibration(cal, path)
    back = load_calibration(path)
    assert np.array_equal(back.P, cal.P) and np.array_equal(back.Q, cal.Q)
    assert np.array_equal(back.world_um, cal.world_um)
    assert back.rig_name == "bench" and back.delay_us == 400.0 and back.created == cal.created
    assert back.config == {"rig": {"name": "bench"}}
    assert not list(tmp_path.glob("cal/*.tmp"))


def test_rig_check_rejects_other_rigs():
    cal = noisy_cal()
    check_rig(cal, "bench", "abc", "c.yaml")
    with pytest.raises(CalibrationError, match="made for rig 'bench', but the config is rig 'x'"):
        check_rig(cal, "x", "abc", "c.yaml")
    with pytest.raises(CalibrationError, match="different camera settings or views"):
        check_rig(cal, "bench", "zzz", "c.yaml")


def test_unreadable_or_foreign_files_are_clear_errors(tmp_path):
    with pytest.raises(CalibrationError, match="cannot read"):
        load_calibration(tmp_path / "none.yaml")
    other = tmp_path / "other.yaml"
    other.write_text("rig: {name: x}\n")
    with pytest.raises(CalibrationError, match="not a dropwatch calibration file"):
        load_calibration(other)
    cal = noisy_cal()
    save_calibration(cal, tmp_path / "ok.yaml")
    text = (tmp_path / "ok.yaml").read_text().replace("P:\n", "P_renamed:\n", 1)
    (tmp_path / "broken.yaml").write_text(text)
    with pytest.raises(CalibrationError, match=r"broken\.yaml: P is missing$"):
        load_calibration(tmp_path / "broken.yaml")


def test_degenerate_sets_raise_calibration_errors():
    world = cube_points_um((0, 0, 0), 400)
    uv = stereo.project(P, world)
    with pytest.raises(CalibrationError, match="at least 6"):
        fit_calibration(world[:4], uv[:4], uv[:4])
    flat = world[world[:, 2] == 0]
    with pytest.raises(CalibrationError, match="coplanar"):
        fit_calibration(flat, stereo.project(P, flat), stereo.project(Q, flat))
