"""The closed_loop section (issue 6): the loop keeps the drifting nozzle's droplets within the
tolerance where the open loop does not, the drift alarms before any droplet is out, and a
clogged nozzle alarms within the bound."""

import copy

import pytest
from matplotlib.figure import Figure

from dropwatch.config import parse_config
from dropwatch.evaluation import EvalContext, closed_loop


@pytest.fixture(scope="module")
def section(sim_ctx):
    return closed_loop.run(sim_ctx)


def test_closed_loop_keeps_landing_within_tolerance_where_open_loop_does_not(section):
    f = section.figures
    assert not section.unavailable
    cycles = f["scenario"]["cycles"]
    assert f["open_loop"]["cycles"] == f["closed_loop"]["cycles"] == cycles
    assert f["out_of_tolerance_cycles_open"] > 0  # the scenario takes the open loop out
    assert f["out_of_tolerance_cycles_closed"] < f["out_of_tolerance_cycles_open"]
    assert f["rms_reduction"] > 1
    assert f["rms_reduction"] == pytest.approx(f["open_loop"]["error_rms_um"]
                                               / f["closed_loop"]["error_rms_um"])
    assert f["corrections_sent"] == f["closed_loop"]["corrections"] > 0
    assert f["open_loop"]["corrections"] == 0


def test_drift_alarms_before_the_first_droplet_out_of_tolerance(section):
    f = section.figures
    first_out = f["open_loop"]["first_out_of_tolerance_cycle"]
    assert first_out is not None
    assert f["open_loop_first_drift_alarm_cycle"] < first_out
    assert f["drift_alarm_before_out_of_tolerance"] is True


def test_clogged_nozzle_alarms_within_the_bound(section):
    clog, s = section.figures["clog"], section.figures["scenario"]
    assert clog["clog_cycle"] >= s["baseline_cycles"]  # clogged while monitoring, not before
    assert clog["nozzle_fault_cycle"] is not None
    assert 1 <= clog["latency_cycles"] <= clog["bound_cycles"]


def test_plot_overlays_open_and_closed_loop(section):
    fig = section.plots["landing_error"]
    assert isinstance(fig, Figure) and len(fig.axes) == 3
    labels = [line.get_label() for line in fig.axes[0].get_lines()]
    assert "open loop" in labels and "closed loop" in labels


def test_unavailable_without_a_simulated_strobe(sim_ctx, monkeypatch):
    raw = copy.deepcopy(sim_ctx.config.raw)
    raw["strobe"] = {"type": "serial", "port": "/dev/ttyACM0"}  # parsed only: never opened
    config = parse_config(raw, sim_ctx.registry, "real-strobe.yaml")
    ctx = EvalContext(config, sim_ctx.registry, quick=True)
    monkeypatch.setattr(ctx, "rig", lambda *a: pytest.fail("built a rig"))
    monkeypatch.setattr(ctx, "calibration", lambda: pytest.fail("calibrated"))
    s = closed_loop.run(ctx)
    assert "strobe type sim" in s.unavailable and "'serial'" in s.unavailable
    assert not s.figures and not s.plots
