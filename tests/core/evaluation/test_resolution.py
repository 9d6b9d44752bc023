"""The resolution section (§4.1, Fig. 9) on the simulated rig, quick mode."""

import numpy as np
import pytest
from matplotlib.figure import Figure

from dropwatch.evaluation import resolution
from dropwatch.geometry import stereo
from dropwatch.geometry.calibration import grid_points_um


@pytest.fixture(scope="module")
def section(sim_ctx):
    return resolution.run(sim_ctx)


def test_resolution_is_the_papers_order_and_uniform(section):
    f = section.figures
    assert f["grid_points_per_axis"] == 3
    assert all(np.isfinite(v) for v in f.values())
    for a in "xy":
        assert 2.3 < f[f"{a}_mean_um_per_px"] < 2.7  # paper: ≈ 2.52 µm/px on X-Y
        assert f[f"{a}_min_um_per_px"] <= f[f"{a}_mean_um_per_px"] <= f[f"{a}_max_um_per_px"]
    # Z moves both views at once: finer (fewer µm per pixel) than X and Y, as in the paper.
    assert f["z_mean_um_per_px"] < min(f["x_mean_um_per_px"], f["y_mean_um_per_px"])
    for a in "xyz":
        assert 1.0 <= f[f"{a}_max_over_min"] < 1.2 and 0 <= f[f"{a}_cv"] < 0.05
    assert isinstance(section.plots["resolution"], Figure)


def test_figures_come_from_the_calibrations_matrices(ctx, section):
    cal = ctx.calibration()
    c = ctx.config.core.calibration
    res = stereo.resolution_um_per_px(cal.P, cal.Q, grid_points_um(c.centre_um, c.cube_um, 3))
    f = section.figures
    assert f["x_mean_um_per_px"] == pytest.approx(res[:, 0].mean())
    assert f["z_max_um_per_px"] == pytest.approx(res[:, 2].max())
    assert f["y_max_over_min"] == pytest.approx(res[:, 1].max() / res[:, 1].min())
    assert f["xy_mean_um_per_px"] == pytest.approx(res[:, :2].mean())


def test_a_stronger_lens_gives_a_finer_resolution(ctx):
    # Scaling the image by 2 about the origin (as twice the magnification would) halves µm/px.
    cal = ctx.calibration()
    S = np.diag([2.0, 2.0, 1.0])
    c = ctx.config.core.calibration
    pts, base = resolution.resolution_grid(cal, c.centre_um, c.cube_um, 3)
    doubled = stereo.resolution_um_per_px(S @ cal.P, S @ cal.Q, pts)
    assert np.allclose(doubled, base / 2)
    s = resolution.build_section(pts, doubled, 3)
    assert s.figures["x_mean_um_per_px"] == pytest.approx(base[:, 0].mean() / 2)
