"""The §4.5 gauge R&R section, in quick mode on the simulated rig (one run shared by the tests)."""

import math

import numpy as np
import pytest
from matplotlib.figure import Figure

from dropwatch.config import load_config
from dropwatch.evaluation import EvalContext
from dropwatch.evaluation import anova as grr
from dropwatch.evaluation import gauge_rr as study
from dropwatch.plugin_host import build_registry, make_plugin_manager


@pytest.fixture(scope="module")
def section():
    registry = build_registry(make_plugin_manager())
    ctx = EvalContext(load_config(None, registry), registry, quick=True)
    return study.run(ctx)


def test_design_and_anova_degrees_of_freedom(section):
    y = np.asarray(section.figures["measurements_x_um"])
    assert y.shape == (3, 2, 3)  # quick: 3 points × 2 calibrations × 3 repeats
    p, o, n = y.shape
    full = {r["source"]: r["df"] for r in section.figures["anova_full"]["rows"]}
    assert full == {grr.PART: p - 1, grr.OPERATOR: o - 1, grr.INTERACTION: (p - 1) * (o - 1),
                    grr.REPEATABILITY: p * o * (n - 1), grr.TOTAL: p * o * n - 1}
    reduced = section.figures["anova_reduced"]
    if section.figures["interaction_pooled"]:
        dfs = {r["source"]: r["df"] for r in reduced["rows"]}
        assert dfs == {grr.PART: p - 1, grr.OPERATOR: o - 1,
                       grr.REPEATABILITY: p * o * n - p - o + 1, grr.TOTAL: p * o * n - 1}
        assert len(section.tables[1].rows) == 4  # both ANOVA tables are shown
    else:
        assert reduced is None


def test_measured_x_is_near_the_test_points(section):
    y = np.asarray(section.figures["measurements_x_um"])
    np.testing.assert_allclose(y.mean(axis=(1, 2)), [40, 50, 60], atol=2.0)


def test_part_to_part_dominates_and_ndc_is_large(section):
    comps = section.figures["components"]
    assert comps["part_to_part"]["percent_contribution"] > 90
    assert comps["total_grr"]["percent_contribution"] < 10
    assert section.figures["ndc"] >= 10


def test_figures_equal_a_recomputation_from_the_measurements(section):
    res = grr.gauge_rr(np.asarray(section.figures["measurements_x_um"]))
    assert section.figures["ndc"] == res.ndc
    assert section.figures["interaction_pooled"] == res.interaction_pooled
    assert section.figures["anova_full"] == res.full_anova.to_dict()
    for name, _ in study.COMPONENT_LABELS:
        mine, theirs = section.figures["components"][name], getattr(res.components, name)
        for key, value in mine.items():
            assert value == pytest.approx(getattr(theirs, key), rel=1e-12, abs=1e-12), (name, key)
    assert list(section.figures["range_chart"]["points"]) == list(res.range_chart.points)
    assert section.figures["xbar_chart"]["upper"] == pytest.approx(res.xbar_chart.upper)
    # the Table 3 row of part-to-part shows the same % contribution
    table3 = next(t for t in section.tables if t.title.startswith("Table 3"))
    row = next(r for r in table3.rows if r[0] == "Part-to-part")
    assert row[2] == pytest.approx(res.components.part_to_part.percent_contribution, abs=1e-4)


def test_plots_are_figures_with_control_limits(section):
    assert {"r_chart", "xbar_chart"} <= set(section.plots)
    assert all(isinstance(f, Figure) for f in section.plots.values())
    chart = section.figures["range_chart"]
    ax = section.plots["r_chart"].axes[0]
    levels = {round(line.get_ydata()[0], 9) for line in ax.get_lines()
              if len(set(line.get_ydata())) == 1}
    assert {round(chart["centre"], 9), round(chart["upper"], 9)} <= levels


def test_table4_has_x_y_z_rows(section):
    table4 = next(t for t in section.tables if t.title.startswith("Table 4"))
    axes = [r[2] for r in table4.rows]
    assert sorted(axes) == ["X", "Y", "Z"]
    for row in table4.rows:
        assert row[3] + row[4] == pytest.approx(100.0, abs=1e-3)
        assert row[4] > 90
    (entry,) = section.figures["table4"].values()
    assert entry["sigma_used_um"] == pytest.approx(14.43, abs=1e-6)
    for axis in "XYZ":
        m = np.asarray(entry[axis]["measurements_um"])
        assert entry[axis]["total_grr"] == pytest.approx(
            grr.gauge_rr(m).components.total_grr.percent_contribution)


def test_spacing_for_sigma():
    for k in (3, 5):
        d = study.spacing_for_sigma(7.21, k)
        assert np.std(d * np.arange(k), ddof=1) == pytest.approx(7.21)
    assert study.spacing_for_sigma(math.sqrt(2.5) * 10, 5) == pytest.approx(10.0)
