"""The calibration-quality section on the simulated rig, quick mode."""

import dataclasses

import numpy as np
import pytest
from matplotlib.figure import Figure

from dropwatch.evaluation import calibration_quality
from dropwatch.geometry import stereo


@pytest.fixture(scope="module")
def section(sim_ctx):
    return calibration_quality.run(sim_ctx)


def test_calibration_figures_are_plausible(section):
    f = section.figures
    assert f["points"] == 27
    assert all(np.isfinite(v) for v in f.values() if isinstance(v, float))
    assert f["model"] == "mirror" and set(f["lens"]) == {"real", "mirror"}
    assert 0 < f["rms_real_px"] < 0.2 and 0 < f["rms_mirror_px"] < 0.2
    assert 0 < f["error_3d_mean_um"] <= f["error_3d_max_um"] < 1.0
    assert 1.0 < f["condition_real"] < 1e3 and 1.0 < f["condition_mirror"] < 1e3
    assert isinstance(section.plots["residuals"], Figure)


def test_figures_match_the_calibration(ctx, section):
    cal = ctx.calibration()
    f = section.figures
    assert f["rms_real_px"] == pytest.approx(cal.rms_px["real"])
    assert f["rms_mirror_px"] == pytest.approx(cal.rms_px["mirror"])
    assert f["condition_mirror"] == pytest.approx(cal.condition["mirror"])
    per_point = section.tables[1]
    assert len(per_point.rows) == 27
    assert [r[6] for r in per_point.rows] == pytest.approx(cal.error_3d_um.tolist())
    assert np.allclose([r[1:4] for r in per_point.rows], cal.world_um)
    # Through the model's lens: the distorted projection of each stage position.
    lens = cal.lens["mirror"]
    mirror = np.linalg.norm(lens.distort(stereo.project(cal.Q, cal.world_um))
                            - cal.uv_mirror_px, axis=1)
    assert [r[5] for r in per_point.rows] == pytest.approx(mirror.tolist())
    assert stereo.rms(mirror) == pytest.approx(cal.rms_px["mirror"])


def test_a_displaced_centroid_shows_at_its_point(ctx):
    cal = ctx.calibration()
    uv = cal.uv_real_px.copy()
    uv[5] += (3.0, 0.0)  # one bad target
    bad = dataclasses.replace(cal, uv_real_px=uv)
    s = calibration_quality.build_section(bad)
    real = [r[4] for r in s.tables[1].rows]
    assert int(np.argmax(real)) == 5 and real[5] > 1.0
    assert s.figures["rms_real_px"] > 0.2
