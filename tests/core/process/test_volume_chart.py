"""The volume control chart of a nozzle's process, driven with synthetic droplets: the cycle's
mean volume of its sized droplets is charted (cycles not sized are left out), a shift raises
one ``process_drift`` of quantity ``volume``, ``target_volume_pl`` is its centre line, and a
run with nothing sized has no volume chart and its other charts as before."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from dropwatch.config import ProcessSection
from dropwatch.process.nozzle_process import NozzleProcess
from dropwatch.types import Droplet, DropletStatus, EventKind, Velocity
from dropwatch_plugins.policies.integral import IntegralPolicy, IntegralSettings

D1, D2 = 400.0, 700.0
N, BASE = 5, 5  # subgroup_cycles, baseline_subgroups
BASELINE_CYCLES = N * BASE


def cycle(process, c, rng, volume_pl, x_um=0.0):
    """One landed cycle (a vertical 1 m/s droplet with 0.3 µm scatter, displaced by ``x_um``)
    whose two droplets have volume ``volume_pl`` ± 0.5 pL (NaN: not sized); its events."""
    p1 = np.array([x_um, 0.0, -400.0]) + rng.normal(0.0, 0.3, 3)
    p2 = p1 + np.array([0.0, 0.0, -300.0]) + rng.normal(0.0, 0.3, 3)
    droplets = [Droplet(c, 2 * c + k, float(c), d, DropletStatus.OK, *p,
                        volume_pl=volume_pl + rng.normal(0.0, 0.5))
                for k, (d, p) in enumerate(((D1, p1), (D2, p2)))]
    v = (p2 - p1) / (D2 - D1)
    _, events = process.observe(droplets, Velocity(*map(float, v)), c, float(c))
    return events


def volume_drifts(events_by_cycle):
    return [c for c, events in events_by_cycle for e in events
            if e.kind is EventKind.PROCESS_DRIFT and e.details["quantity"] == "volume"]


def section(**options):
    return ProcessSection(**{"subgroup_cycles": N, "baseline_subgroups": BASE, **options})


@pytest.mark.parametrize("chart", ["ewma", "xbar_s"])
def test_a_volume_shift_raises_one_drift_with_every_other_cycle_sized(chart):
    rng = np.random.default_rng(16)
    # a long baseline: X-bar/S limits from subgroups of 2 sized cycles need many of them
    process = NozzleProcess(section(chart=chart, baseline_subgroups=4 * BASE))
    baseline_cycles = 4 * BASELINE_CYCLES
    shift_at = baseline_cycles + 10 * N  # ten subgroups in control first
    events = []
    for c in range(shift_at + 10 * N):
        volume = 113.0 if c < shift_at else 120.0  # +6 %: 20 σ of a cycle's mean
        events.append((c, cycle(process, c, rng, volume if c % 2 == 0 else math.nan)))
    assert "volume" in process.charts
    drifts = volume_drifts(events)
    after = [c for c in drifts if c >= shift_at]
    # found within the two subgroups after the shift, once (the chart stays out: no re-alarm);
    # in control, the EWMA's false alarms are one per ~19,000 subgroups (X-bar/S: one per ~180)
    assert len(after) == 1 and after[0] < shift_at + 2 * N
    if chart == "ewma":
        assert drifts == after
    drift = next(e for c, ev in events for e in ev if e.kind is EventKind.PROCESS_DRIFT
                 and e.details["quantity"] == "volume" and c >= shift_at)
    assert drift.details["mean"] == pytest.approx(120.0, abs=1.0)
    assert process.target_volume_pl == pytest.approx(113.0, abs=0.3)  # the baseline's mean
    summary = process.summary()["volume_pl"]
    # the running statistics since the baseline take the sized cycles only
    assert summary["n"] == sum(1 for c in range(baseline_cycles, shift_at + 10 * N) if c % 2 == 0)


def test_a_configured_target_volume_is_the_centre_line():
    rng = np.random.default_rng(3)
    process = NozzleProcess(section(target_volume_pl=100.0))
    events = [(c, cycle(process, c, rng, 113.0)) for c in range(BASELINE_CYCLES + 3 * N)]
    assert process.charts["volume"].ewma.target == 100.0
    assert volume_drifts(events) == [BASELINE_CYCLES + N - 1]  # the first charted subgroup


def test_with_nothing_sized_there_is_no_volume_chart_and_the_others_run_as_before():
    def run(volume):
        rng = np.random.default_rng(5)
        process = NozzleProcess(section())
        events = [e for c in range(BASELINE_CYCLES + 20 * N)
                  for e in cycle(process, c, rng, volume)]
        return process, events

    unsized, events = run(math.nan)
    sized, _ = run(113.0)
    assert set(unsized.charts) == {"landing_x", "landing_y", "speed", "angle"}
    assert set(sized.charts) == set(unsized.charts) | {"volume"}
    assert "volume_pl" not in unsized.summary() and unsized.target_volume_pl is None
    # the same droplets otherwise: the landing charts are the same with or without size
    for name in unsized.charts:
        assert dataclasses.asdict(unsized.charts[name].ewma) == \
            dataclasses.asdict(sized.charts[name].ewma)
    assert not [e for e in events if e.kind is EventKind.PLUGIN_FAULT]


def test_volume_is_watched_not_corrected_the_policy_steps_as_without_it():
    """A landing drift the integral policy corrects, with and without a volume step: the same
    corrections, step for step; only the run whose volume stepped has a volume drift."""

    def run(step_pl):
        rng = np.random.default_rng(7)
        process = NozzleProcess(section(), IntegralPolicy(IntegralSettings()))
        events = []
        for c in range(BASELINE_CYCLES + 40 * N):
            volume = 113.0 + (step_pl if c >= BASELINE_CYCLES + 10 * N else 0.0)
            # the head offset in effect moves the landing point, as on the printer
            x = 0.05 * max(0, c - BASELINE_CYCLES) + process.offset_um[0]
            for e in cycle(process, c, rng, volume, x_um=x):
                events.append((c, e))
                if e.kind is EventKind.CORRECTION:  # the target applied it
                    d = e.details
                    process.take_correction((process.offset_um[0] + d["dx_um"],
                                             process.offset_um[1] + d["dy_um"]),
                                            process.drive_offset_V + d["d_drive_V"])
        return events

    def corrections(events):
        return [(c, e.details) for c, e in events if e.kind is EventKind.CORRECTION]

    steady, stepped = run(0.0), run(15.0)
    assert len(corrections(steady)) >= 3  # the drift is corrected
    assert corrections(stepped) == corrections(steady)
    def drifts(events):
        return volume_drifts([(c, [e]) for c, e in events])

    assert drifts(steady) == [] and len(drifts(stepped)) == 1
