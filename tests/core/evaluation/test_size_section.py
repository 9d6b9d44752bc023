"""The ``size`` section: volume error against the simulated truth across the cube, both
polarities, the lens distortion's share, the naive 50 %-contour method beside the product's, the
repeatability of a droplet at rest, spheroids where the simulator jets them; and its targets."""

import copy
import math
from pathlib import Path

import pytest
from matplotlib.figure import Figure

from dropwatch.config import parse_config
from dropwatch.evaluation import EvalContext, size, size_shots, targets
from dropwatch.evaluation.sections import section_keys


@pytest.fixture(scope="module")
def section(sim_ctx):
    return size.run(sim_ctx)  # the quick grid: 20 and 70 µm at two opposite corners


def by_diameter(stats, method, d):
    return stats[method]["by_diameter_um"][d]


def test_size_is_a_section_of_the_report():
    assert "size" in section_keys()


def test_every_droplet_of_the_grid_is_sized_by_both_product_methods(section):
    f = section.figures
    assert f["diameters_um"] == [20.0, 70.0] and f["polarities"] == ["dark", "bright"]
    for method in size.PRODUCT:
        s = f["spheres"][method]["all"]
        assert s["shots"] == 2 * 2 * f["points"] and s["measured"] == s["shots"], s
        assert set(f["spheres"][method]["by_polarity"]) == {"dark", "bright"}


def test_the_grid_spans_the_mirror_views_defocus_and_the_fit_finds_it(section):
    blur = section.figures["blur_px"]
    lo, hi = blur["mirror_true_px"]
    assert 2.0 < lo < hi - 1.0 and hi > 3.5  # the mirror defocused, to different degrees
    assert blur["mirror_fitted_px"] == pytest.approx(blur["mirror_true_px"], abs=0.1)
    assert blur["real_true_px"][1] < 1.0


def test_large_spheres_meet_the_volume_target_and_small_ones_are_within_10_percent(section):
    spheres = section.figures["spheres"]
    big, small = by_diameter(spheres, "full", 70.0), by_diameter(spheres, "full", 20.0)
    assert big["mean_abs_pct"] <= targets.SIZE_SPHERE_MEAN_ABS_PCT
    # A 20 µm droplet is 8 px; in the mirror view blurred by σ 2.3-3.8 px no row reaches half
    # contrast, and its size rests on the fitted ellipse alone (the README states this miss:
    # 10 % on the full grid; 3-5 % on these four shots).
    assert small["mean_abs_pct"] <= 10.0
    assert set(spheres["full"]["by_diameter_and_polarity"]) == {
        "20 µm dark", "20 µm bright", "70 µm dark", "70 µm bright"}


def test_without_lens_distortion_a_large_droplets_volume_is_within_half_a_percent(section):
    # The simulator draws the disk without the distortion's change of size while the
    # calibration's lens term scales it: the share the rig without distortion removes.
    plain = section.figures["no_distortion"]
    assert abs(by_diameter(plain, "full", 70.0)["bias_pct"]) <= 0.5
    assert plain["full"]["all"]["measured"] == plain["full"]["all"]["shots"]


def test_the_naive_contour_method_underestimates_several_times_more(section):
    spheres = section.figures["spheres"]
    for d in (20.0, 70.0):
        naive, full = by_diameter(spheres, "naive", d), by_diameter(spheres, "full", d)
        assert naive["bias_pct"] < -3.0
        assert naive["mean_abs_pct"] > 3.0 * full["mean_abs_pct"]


def test_a_large_droplet_at_rest_repeats_within_the_target(section):
    rep = section.figures["repeatability"]
    assert rep["frames"] == 8 and set(rep["by_diameter_um"]) == {20.0, 70.0}
    for method in size.PRODUCT:
        assert rep["by_diameter_um"][70.0][method] <= targets.SIZE_REPEATABILITY_PCT, method
    # 20 µm: the mirror fit's size-blur trade-off (see above) scatters it; reported, not met.
    assert math.isfinite(rep["by_diameter_um"][20.0]["full"])
    assert rep["worst_full_pct"] == max(r["full"] for r in rep["by_diameter_um"].values())


def test_spheroids_are_measured_or_said_unavailable(section, sim_ctx):
    f = section.figures
    fields = type(sim_ctx.config.plugins["strobe"].settings).model_fields
    if "droplet_aspect" not in fields:
        assert f["spheroids"] is None and f["met"]["full"]["spheroids"] is None
        assert f["spheroids_unavailable"].startswith("spheroids: not available in this sim")
        assert any(n.startswith("spheroids: not available") for n in section.notes)
        return
    s = f["spheroids"]["full"]
    assert s["all"]["measured"] == s["all"]["shots"]
    assert set(s["by_aspect"]) == {round(a, 3) for a in size.ASPECTS}
    assert s["all"]["mean_abs_pct"] <= targets.SIZE_SPHEROID_MEAN_ABS_PCT


def test_the_targets_table_and_anchors_are_the_targets_modules(section):
    f = section.figures
    assert f["targets"] == {"sphere_mean_abs_pct": 1.5, "spheroid_mean_abs_pct": 3.0,
                            "spheroid_max_aspect": 1.3, "repeatability_pct": 0.5}
    assert f["anchors"] == {"one_camera_cv_pct": 6.0, "two_views_pct": 1.0}
    table = next(t for t in section.tables if t.title.startswith("Targets"))
    assert [r[2] for r in table.rows] == [m for m in size.PRODUCT for _ in range(3)]
    assert size.PRODUCT == ("full", "sizer", "sizer_parked")
    assert isinstance(section.plots["volume_error"], Figure)


def test_a_target_is_met_only_when_every_shot_was_measured():
    stats = {"shots": 4, "measured": 3, "mean_abs_pct": 0.1}
    figures = {"spheres": {m: {"all": stats} for m in size.PRODUCT}, "spheroids": None,
               "repeatability": {f"worst_{m}_pct": 0.1 for m in size.PRODUCT}}
    met = size.met(figures)
    assert met["full"] == {"spheres": False, "spheroids": None, "repeatability": True}
    figures["spheres"]["full"]["all"] = {**stats, "measured": 4}
    assert size.met(figures)["full"]["spheres"] is True


def test_the_detectors_size_gate_is_lowered_below_the_smallest_droplet(sim_ctx):
    gate = sim_ctx.config.plugins["detector"].settings.min_diameter_um
    assert gate > 20.0  # the default would call a 20 µm droplet a satellite
    assert size_shots.detector_changes(sim_ctx.config, 20.0) == {
        "detector": {"min_diameter_um": 15.0}}
    assert size_shots.detector_changes(sim_ctx.config, 60.0) == {}


def test_unavailable_without_a_strobe_that_jets_a_chosen_size(sim_ctx, monkeypatch):
    raw = copy.deepcopy(sim_ctx.config.raw)
    raw["strobe"] = {"type": "serial", "port": "/dev/ttyACM0"}  # parsed only: never opened
    ctx = EvalContext(parse_config(raw, sim_ctx.registry, "real-strobe.yaml"),
                      sim_ctx.registry, quick=True)
    monkeypatch.setattr(ctx, "rig", lambda *a: pytest.fail("built a rig"))
    monkeypatch.setattr(ctx, "calibration", lambda: pytest.fail("calibrated"))
    s = size.run(ctx)
    assert "the strobe (serial) cannot set droplet_diameter_um" in s.unavailable
    assert not s.figures and not s.plots


def test_the_readme_states_the_targets_and_anchors_of_the_targets_module():
    readme = (Path(__file__).resolve().parents[3] / "README.md").read_text()
    row = next(line for line in readme.splitlines()
               if line.startswith("| mean \\|volume error\\|, spheres 20–70 µm"))
    assert f"≤ {targets.SIZE_SPHERE_MEAN_ABS_PCT:g} %" in row
    assert f"under {targets.SIZE_ANCHOR_TWO_VIEWS_PCT:g} % for axisymmetric drops" in row
    row = next(line for line in readme.splitlines()
               if line.startswith("| mean \\|volume error\\|, spheroids"))
    assert f"aspect up to {targets.SIZE_SPHEROID_MAX_ASPECT:g}" in row
    assert f"≤ {targets.SIZE_SPHEROID_MEAN_ABS_PCT:g} %" in row
    row = next(line for line in readme.splitlines() if line.startswith("| repeatability, 1 σ"))
    assert f"≤ {targets.SIZE_REPEATABILITY_PCT:g} %" in row
    assert f"about {targets.SIZE_ANCHOR_ONE_CAMERA_CV_PCT:g} % coefficient of variation" in row
    assert "dropwatch evaluate --sections size --out report" in readme
