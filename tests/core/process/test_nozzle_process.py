"""A nozzle's process, driven directly with synthetic droplets (no rig): where a droplet lands on
known geometry, the target, the landing tolerance, the drift charts, the nozzle's health, how a
policy's proposal becomes correction events, and the closed loop with the default policy on a
plant simulated here (landing error = drift + applied offset + noise; speed from the drive)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.stats import poisson

from dropwatch.config import ProcessSection
from dropwatch.process.nozzle_process import TIP_CYCLES, NozzleProcess
from dropwatch.types import CorrectionProposal, Droplet, DropletStatus, EventKind, Velocity
from dropwatch_plugins.policies.integral import IntegralPolicy, IntegralSettings

OK, MISSING = DropletStatus.OK, DropletStatus.MISSING
NOZZLE_UM = (0.0, 0.0, 0.0)  # where the synthetic droplets come from: the tip they trace back to
D1, D2 = 400.0, 700.0  # strobe delays, µs
G_UM_US2 = 9.80665e-6  # standard gravity in µm/µs², written out here, not taken from the code
N, BASE = 5, 5  # subgroup_cycles, baseline_subgroups
BASELINE_CYCLES = N * BASE
FIRST_CALL = BASELINE_CYCLES + N - 1  # the cycle at which the first monitored subgroup closes


def section(**options) -> ProcessSection:
    return ProcessSection(**{"subgroup_cycles": N, "baseline_subgroups": BASE, "settle_cycles": 2,
                             "landing_tolerance_um": 10.0, "clog_cycles": 3,
                             "missing_window_cycles": 20, **options})


def cycle_droplets(cycle, p1_um, v_m_s, status=OK):
    """The cycle's two droplets, the first at ``p1_um`` (µm) and the second where ``v_m_s`` (m/s
    is µm/µs) carries it by the second delay, and their velocity (None unless both are ok)."""
    p1 = np.asarray(p1_um, dtype=float)
    v = np.asarray(v_m_s, dtype=float)
    if status is not OK:
        return [Droplet(cycle, 2 * cycle, float(cycle), D1, status),
                Droplet(cycle, 2 * cycle + 1, float(cycle), D2, status)], None
    p2 = p1 + v * (D2 - D1)
    return [Droplet(cycle, 2 * cycle, float(cycle), D1, OK, *p1),
            Droplet(cycle, 2 * cycle + 1, float(cycle), D2, OK, *p2)], Velocity(*map(float, v))


def jet(process, cycle, x_um=0.0, y_um=0.0, speed_m_s=1.0, vx_m_s=0.0, vy_m_s=0.0, status=OK):
    """One cycle of a nozzle at NOZZLE_UM whose droplet left it displaced by (x, y) µm with
    velocity (vx, vy, −speed): seen at D1, it lands straight below that if vx = vy = 0."""
    v = np.array([vx_m_s, vy_m_s, -speed_m_s])
    p1 = np.asarray(NOZZLE_UM) + np.array([x_um, y_um, 0.0]) + v * D1
    droplets, velocity = cycle_droplets(cycle, p1, v, status)
    return process.observe(droplets, velocity, cycle, float(cycle))


def noisy(process, cycles, rng, x=lambda c: 0.0, y=lambda c: 0.0, sigma_um=0.3,
          speed_sigma_m_s=0.002, angle_sigma_m_s=2e-4, start=0):
    """Run ``cycles`` cycles of scatter about the displacement x(c), y(c); all samples and
    events, by cycle."""
    samples, events = {}, []
    for c in range(start, start + cycles):
        s, e = jet(process, c, x(c) + rng.normal(0.0, sigma_um), y(c) + rng.normal(0.0, sigma_um),
                   1.0 + rng.normal(0.0, speed_sigma_m_s), rng.normal(0.0, angle_sigma_m_s),
                   rng.normal(0.0, angle_sigma_m_s))
        samples[c] = s
        events += e
    return samples, events


def of_kind(events, kind, **details):
    return [e for e in events if e.kind is kind
            and all(e.details.get(k) == v for k, v in details.items())]


def ballistic_flight_us(h_um, vz_um_us):
    """Time to fall h under gravity from vertical velocity vz (< 0): z = vz t − g t²/2 = −h."""
    return (vz_um_us + math.sqrt(vz_um_us ** 2 + 2.0 * G_UM_US2 * h_um)) / G_UM_US2


# -- where a droplet lands -------------------------------------------------------------------------


def test_landing_without_drag_is_the_ballistic_closed_form():
    process = NozzleProcess(section(standoff_um=1000.0))
    p1, v = np.array([3.0, -2.0, -400.0]), np.array([0.02, -0.01, -1.0])
    sample, _ = process.observe(*cycle_droplets(0, p1, v), 0, 0.0)
    t = ballistic_flight_us(600.0, -1.0)  # substrate 1000 µm below the tip, droplet at −400
    assert 595.0 < t < 600.0  # gravity shortens the 600 µs flight
    assert sample.flight_us == pytest.approx(t, rel=1e-9)
    assert (sample.landing_x_um, sample.landing_y_um) == pytest.approx(
        (3.0 + 0.02 * t, -2.0 - 0.01 * t), rel=1e-9)
    assert sample.landed
    assert math.isnan(sample.error_x_um) and math.isnan(sample.error_y_um)  # no target yet


def test_landing_of_a_scanning_head_carries_the_scan_also_over_the_first_delay():
    # 200 mm/s along +X and 50 mm/s along −Y: 0.2 and −0.05 µm/µs
    process = NozzleProcess(section(standoff_um=1000.0, scan_velocity_mm_s=(200.0, -50.0)))
    p1, v = np.array([3.0, -2.0, -400.0]), np.array([0.02, -0.01, -1.0])
    sample, _ = process.observe(*cycle_droplets(0, p1, v), 0, 0.0)
    t = ballistic_flight_us(600.0, -1.0)  # the scan is horizontal: the same flight time
    assert sample.flight_us == pytest.approx(t, rel=1e-9)
    # from the jet to the first strobe the head (and the droplet with it) moved scan·D1, and
    # the droplet carries the scan velocity on top of its own for the rest of the flight
    assert sample.landing_x_um == pytest.approx(3.0 + (0.02 + 0.2) * t + 0.2 * D1, rel=1e-9)
    assert sample.landing_y_um == pytest.approx(-2.0 + (-0.01 - 0.05) * t - 0.05 * D1, rel=1e-9)


def test_landing_with_air_drag_of_a_scanning_head_matches_an_ode_solver():
    # Stokes drag acts on the droplet's velocity through the still air over the substrate: its
    # own plus the scan's
    d_um = 50.0
    tau_us = 997.0 * (d_um * 1e-6) ** 2 / (18.0 * 1.81e-5) * 1e6  # ρ d² / 18 μ, water in air
    process = NozzleProcess(section(standoff_um=1000.0, droplet_diameter_um=d_um,
                                    scan_velocity_mm_s=(200.0, 0.0)))
    p1, v = np.array([3.0, -2.0, -400.0]), np.array([0.02, -0.01, -1.0])
    sample, _ = process.observe(*cycle_droplets(0, p1, v), 0, 0.0)

    def rhs(t, state):
        u = state[3:]
        return np.r_[u, -u / tau_us + np.array([0.0, 0.0, -G_UM_US2])]

    def hit(t, state):
        return state[2] + 1000.0
    hit.terminal = True
    sol = solve_ivp(rhs, (0.0, 1e5), np.r_[p1, v + [0.2, 0.0, 0.0]], events=hit, rtol=1e-11,
                    atol=1e-12)
    t_ref, end = sol.t_events[0][0], sol.y_events[0][0]
    assert sample.flight_us == pytest.approx(t_ref, rel=1e-7)
    assert sample.landing_x_um == pytest.approx(end[0] + 0.2 * D1, abs=1e-5)
    assert sample.landing_y_um == pytest.approx(end[1], abs=1e-5)
    assert sample.flight_us > ballistic_flight_us(600.0, -1.0)  # drag slows it


def test_landing_sigma_of_a_vertical_droplet_is_the_closed_form():
    # x = x1 + vx·t with v = (x2 − x1)/Δt from two positions of σ each: σ²(1 − 2t/Δt + 2t²/Δt²)
    s = 0.3
    process = NozzleProcess(section(standoff_um=1000.0, position_sigma_um=s))
    sample, _ = process.observe(*cycle_droplets(0, [0.0, 0.0, -400.0], [0.0, 0.0, -1.0]), 0, 0.0)
    t, dt = sample.flight_us, D2 - D1
    expected = s * math.sqrt(1.0 - 2.0 * t / dt + 2.0 * t * t / (dt * dt))
    assert sample.landing_sigma_x_um == pytest.approx(expected, rel=1e-5)
    assert sample.landing_sigma_y_um == pytest.approx(expected, rel=1e-5)


def test_trajectory_angles_projected_and_true():
    theta, phi = math.radians(2.0), math.radians(30.0)  # 2° from vertical, toward 30° from +X
    v = 1.2 * np.array([math.sin(theta) * math.cos(phi), math.sin(theta) * math.sin(phi),
                        -math.cos(theta)])
    process = NozzleProcess(section())
    sample, _ = process.observe(*cycle_droplets(0, [0.0, 0.0, -480.0], v), 0, 0.0)
    assert sample.angle_deg == pytest.approx(2.0, rel=1e-9)
    assert sample.angle_x_deg == pytest.approx(
        math.degrees(math.atan(math.tan(theta) * math.cos(phi))), rel=1e-9)
    assert sample.angle_y_deg == pytest.approx(
        math.degrees(math.atan(math.tan(theta) * math.sin(phi))), rel=1e-9)
    # a droplet leaning toward −X and −Y has negative projected angles, the true one positive
    sample, _ = process.observe(*cycle_droplets(1, [0.0, 0.0, -400.0], [-0.01, -0.02, -1.0]),
                                1, 1.0)
    assert sample.angle_x_deg == pytest.approx(math.degrees(math.atan(-0.01)))
    assert sample.angle_y_deg == pytest.approx(math.degrees(math.atan(-0.02)))
    assert sample.angle_deg == pytest.approx(math.degrees(math.atan(math.hypot(0.01, 0.02))))


def test_a_cycle_without_two_located_droplets_has_no_sample():
    process = NozzleProcess(section())
    droplets, _ = cycle_droplets(0, [0.0, 0.0, -400.0], [0.0, 0.0, -1.0])
    assert process.observe(droplets, None, 0, 0.0)[0] is None  # no velocity
    assert jet(process, 1, status=MISSING)[0] is None
    # once the droplets traced the tip (and so the substrate, 1000 µm below it), a droplet seen
    # below the substrate cannot land: no sample, not an exception
    for c in range(2, 2 + TIP_CYCLES):
        jet(process, c)
    below = cycle_droplets(99, [0.0, 0.0, -1200.0], [0.0, 0.0, -1.0])
    assert process.observe(*below, 99, 99.0) == (None, [])


def test_a_droplet_measured_rising_is_not_landed():
    # (gravity would bring it down ~0.2 s later: it used to be landed there)
    process = NozzleProcess(section())
    rising = cycle_droplets(0, [0.0, 0.0, -400.0], [0.0, 0.0, 1.0])
    assert process.observe(*rising, 0, 0.0) == (None, [])


# -- target and tolerance --------------------------------------------------------------------------


def test_target_is_learned_from_the_baseline_and_no_error_is_known_before():
    rng = np.random.default_rng(1)
    process = NozzleProcess(section())
    xs = 50.0 + rng.normal(0.0, 0.3, BASELINE_CYCLES)  # 50 µm from anywhere: no target yet
    ys = -20.0 + rng.normal(0.0, 0.3, BASELINE_CYCLES)
    for c in range(BASELINE_CYCLES):
        sample, events = jet(process, c, xs[c], ys[c], 1.0 + rng.normal(0, 0.002))
        assert sample.landing_x_um == pytest.approx(xs[c])  # vertical: lands straight below
        assert math.isnan(sample.error_x_um) and math.isnan(sample.error_y_um)
        assert events == []  # not out of tolerance of a target nobody set
        assert not process.baselined or c == BASELINE_CYCLES - 1
    assert process.baselined
    assert process.target_um == pytest.approx((xs.mean(), ys.mean()), abs=1e-9)
    sample, events = jet(process, BASELINE_CYCLES, 57.0, -20.0)
    assert sample.error_x_um == pytest.approx(57.0 - xs.mean())
    assert sample.error_y_um == pytest.approx(-20.0 - ys.mean())
    sample, events = jet(process, BASELINE_CYCLES + 1, xs.mean() + 12.0, ys.mean())
    assert len(of_kind(events, EventKind.OUT_OF_TOLERANCE)) == 1


def test_a_configured_target_is_used_as_given_from_the_first_droplet():
    rng = np.random.default_rng(2)
    process = NozzleProcess(section(target_um=(5.0, -3.0)))
    noisy(process, BASELINE_CYCLES, rng, x=lambda c: 8.0, y=lambda c: -3.0)
    assert process.target_um == (5.0, -3.0)  # not replaced by the baseline's 8, −3
    sample, events = jet(process, BASELINE_CYCLES, 6.0, -1.0)
    assert (sample.error_x_um, sample.error_y_um) == pytest.approx((1.0, 2.0))
    sample, _ = jet(NozzleProcess(section(target_um=(5.0, -3.0))), 0, 5.5, -3.0)
    assert sample.error_x_um == pytest.approx(0.5)  # known from the very first cycle


@pytest.mark.parametrize("error_um, out", [((6.0, 8.0), False), ((6.0, 8.1), True),
                                           ((-9.9, 0.0), False), ((0.0, -10.5), True)])
def test_out_of_tolerance_is_the_distance_from_the_target(error_um, out):
    process = NozzleProcess(section(target_um=(1.0, 2.0), landing_tolerance_um=10.0))
    sample, events = jet(process, 0, 1.0 + error_um[0], 2.0 + error_um[1])
    found = of_kind(events, EventKind.OUT_OF_TOLERANCE)
    assert len(found) == int(out)
    if out:
        miss = math.hypot(*error_um)
        e = found[0]
        assert f"{miss:.1f} µm" in e.message and "landing_tolerance_um 10" in e.message
        assert e.details["nozzle"] == "0"
        assert e.details["error_um"] == pytest.approx(list(error_um))
        assert e.details["landing_um"] == pytest.approx([1.0 + error_um[0], 2.0 + error_um[1]])


def test_no_landing_tolerance_no_tolerance_events():
    process = NozzleProcess(section(target_um=(0.0, 0.0), landing_tolerance_um=None))
    assert jet(process, 0, 500.0, 0.0)[1] == []


# -- the drift charts ------------------------------------------------------------------------------


@pytest.mark.parametrize("chart", ["ewma", "xbar_s"])
def test_a_slow_drift_is_flagged_before_any_droplet_is_out_of_tolerance(chart):
    rng = np.random.default_rng(3)
    start = N * 20  # a baseline of 20 subgroups, as by default
    process = NozzleProcess(section(chart=chart, baseline_subgroups=20,
                                    landing_tolerance_um=10.0))
    rate = 0.02  # µm per cycle: 10 µm in 500 cycles, open loop (no policy)
    samples, events = noisy(process, start + 1000, rng, x=lambda c: rate * max(0, c - start))
    drift = of_kind(events, EventKind.PROCESS_DRIFT, quantity="landing_x")
    late = of_kind(events, EventKind.OUT_OF_TOLERANCE)
    assert drift and late  # both happen: the drift reaches 20 µm
    assert drift[0].cycle < late[0].cycle
    # well before: the drift is still less than half the tolerance when the chart sees it
    assert rate * (drift[0].cycle - start) < 5.0
    # once per excursion: once the drift is well outside the limits (2 µm: ~15 σ of a
    # subgroup mean), the chart stays out and says nothing more while the drift goes on
    assert [e for e in drift if rate * (e.cycle - start) > 2.0] == []
    assert drift[0].details["nozzle"] == "0" and drift[0].message.startswith("nozzle 0: ")
    assert drift[0].details["mean"] > 0  # the subgroup's landing error that signalled


@pytest.mark.parametrize("chart", ["ewma", "xbar_s"])
def test_a_shift_is_flagged_once_and_again_after_the_chart_came_back(chart):
    rng = np.random.default_rng(4)
    start = N * 20
    process = NozzleProcess(section(chart=chart, baseline_subgroups=20))
    first, back, second, end = (start + N * k for k in (10, 20, 50, 60))
    # +3 µm (about 20 σ of a subgroup mean) for 10 subgroups, then back for 30, then again
    shifted = lambda c: 3.0 if first <= c < back or c >= second else 0.0  # noqa: E731
    _, events = noisy(process, end, rng, y=shifted)
    drift = of_kind(events, EventKind.PROCESS_DRIFT, quantity="landing_y")
    during = [e for e in drift if first <= e.cycle < back or e.cycle >= second]
    # found at once, said once while it lasts, and again the second time: the chart came back
    assert [e.cycle for e in during] == [first + N - 1, second + N - 1]
    onset = during[0]
    assert onset.details["mean"] == pytest.approx(3.0, abs=0.5)
    if chart == "ewma":
        assert onset.details["half_width"] > 0 and "EWMA" in onset.message
        assert onset.details["statistic"] > onset.details["centre"] + onset.details["half_width"]
    else:
        lo, hi = onset.details["limits"]
        assert lo < 0 < hi < onset.details["statistic"]


@pytest.mark.parametrize("chart", ["ewma", "xbar_s"])
def test_an_in_control_process_raises_few_drift_events(chart):
    # Four charts (landing x, y, speed, angle) watch 200 subgroups of an in-control process.
    # With exactly known limits an EWMA chart (λ 0.2, L 3) false-alarms once in ~560
    # subgroups, X-bar/S (n 5, 3σ) once in ~150 (0.27 % for the mean plus 0.39 % for S); limits
    # estimated from a 40-subgroup baseline do worse, by up to twice here. The bound is the
    # Poisson 99.9 % quantile of twice the known-limit rate.
    monitored = 200
    rate = 1 / 560 if chart == "ewma" else 0.0027 + 0.0039
    bound = poisson.ppf(0.999, 2 * 4 * monitored * rate)
    rng = np.random.default_rng(5)
    process = NozzleProcess(section(chart=chart, baseline_subgroups=40, ewma_lambda=0.2,
                                    ewma_width=3.0))
    _, events = noisy(process, N * (40 + monitored), rng)
    drift = of_kind(events, EventKind.PROCESS_DRIFT)
    assert len(drift) <= bound
    assert not of_kind(events, EventKind.OUT_OF_TOLERANCE)


# -- the nozzle's health ---------------------------------------------------------------------------


def test_a_clogged_nozzle_raises_one_fault_within_clog_cycles():
    process = NozzleProcess(section(clog_cycles=3, missing_window_cycles=20))
    events = []
    for c in range(200):
        events += jet(process, c, status=MISSING if c >= 40 else OK)[1]
    faults = of_kind(events, EventKind.NOZZLE_FAULT)
    assert len(faults) == 1  # not again each cycle, nor as a missing fraction on top
    assert 40 <= faults[0].cycle <= 40 + 3 - 1
    assert faults[0].details["fault"] == "clogged" and faults[0].details["nozzle"] == "0"
    assert faults[0].details["cycles"] == 3
    assert "clogged" in faults[0].message


def test_a_nozzle_that_clogs_again_after_recovering_is_reported_again():
    process = NozzleProcess(section(clog_cycles=3, missing_window_cycles=100,
                                    max_missing_fraction=0.5))
    events = []
    for c in range(60):
        events += jet(process, c, status=MISSING if 10 <= c < 14 or 30 <= c < 34 else OK)[1]
    assert [e.cycle for e in of_kind(events, EventKind.NOZZLE_FAULT, fault="clogged")] == [12, 32]


def test_two_missing_droplets_in_a_row_are_not_a_clog():
    process = NozzleProcess(section(clog_cycles=3, max_missing_fraction=0.9))
    events = []
    for c in range(100):
        events += jet(process, c, status=MISSING if c % 4 in (1, 2) else OK)[1]
    assert not of_kind(events, EventKind.NOZZLE_FAULT)


def test_an_intermittent_nozzle_raises_the_missing_fraction_fault_once():
    process = NozzleProcess(section(clog_cycles=3, missing_window_cycles=20,
                                    max_missing_fraction=0.2))
    events = []
    for c in range(200):  # one in three missing, never two in a row
        events += jet(process, c, status=MISSING if c % 3 == 0 else OK)[1]
    faults = of_kind(events, EventKind.NOZZLE_FAULT)
    assert len(faults) == 1 and faults[0].details["fault"] == "missing"
    assert faults[0].cycle == 19  # as soon as the window is full
    assert faults[0].details["missing_fraction"] == pytest.approx(7 / 20)  # 0, 3, …, 18
    assert "max_missing_fraction 0.2" in faults[0].message


def test_no_frame_and_undetected_cycles_do_not_count_as_missing():
    process = NozzleProcess(section(clog_cycles=3, missing_window_cycles=20,
                                    max_missing_fraction=0.2))
    events = []
    for c in range(300):
        if c < 100:  # half the cycles without a frame, a quarter undetected
            status = (DropletStatus.NO_FRAME if c % 2 else
                      DropletStatus.UNDETECTED if c % 4 == 0 else OK)
        elif c < 150:
            status = DropletStatus.NO_FRAME  # the camera is gone for 50 cycles
        else:
            status = DropletStatus.UNDETECTED if c % 3 else OK
        events += jet(process, c, status=status)[1]
    assert not of_kind(events, EventKind.NOZZLE_FAULT)


def test_a_clog_that_clears_is_not_reported_again_as_missing_droplets():
    # (the window used to keep the clog's cycles: the recovered nozzle was at once reported as
    # missing 75 % of its droplets)
    process = NozzleProcess(section(clog_cycles=3, missing_window_cycles=40,
                                    max_missing_fraction=0.2))
    events = []
    for c in range(200):
        events += jet(process, c, status=MISSING if 60 <= c < 90 else OK)[1]
    faults = of_kind(events, EventKind.NOZZLE_FAULT)
    assert [f.details["fault"] for f in faults] == ["clogged"]


# -- a policy's proposals --------------------------------------------------------------------------


class ScriptedPolicy:
    """Records each ProcessState; answers from ``script`` (a list, then ``then``)."""

    def __init__(self, script=(), then=None):
        self.script, self.then, self.states = list(script), then, []

    def propose(self, state):
        self.states.append(state)
        return self.script.pop(0) if self.script else self.then


def run_with(policy, cycles, rng, x=lambda c: 0.0, y=lambda c: 0.0, plant_offset=True,
             **options):
    """A process with ``policy`` on a plant whose landing moves with the applied offset (as
    the head moves): displacement = x(c) + offset."""
    process = NozzleProcess(section(**options), policy)
    samples, events = {}, []
    for c in range(cycles):
        ox, oy = process.offset_um if plant_offset else (0.0, 0.0)
        s, e = noisy(process, 1, rng, x=lambda _: x(c) + ox, y=lambda _: y(c) + oy, start=c)
        samples.update(s)
        events += e
        confirm(process, e)
    return process, samples, events


def confirm(process, events):
    """The correction target's part: it applied each correction and says what is in effect."""
    for event in of_kind(events, EventKind.CORRECTION):
        d = event.details
        process.take_correction((process.offset_um[0] + d["dx_um"],
                                 process.offset_um[1] + d["dy_um"]),
                                process.drive_offset_V + d["d_drive_V"])


def test_a_proposal_becomes_a_correction_event_and_the_offsets_carry_on():
    step = CorrectionProposal(dx_um=1.5, dy_um=-0.5, d_drive_V=0.1)
    policy = ScriptedPolicy([step, step])
    process, samples, events = run_with(policy, FIRST_CALL + 30, np.random.default_rng(6))
    corrections = of_kind(events, EventKind.CORRECTION)
    assert len(corrections) == 2
    first, second = corrections
    assert first.cycle == FIRST_CALL == policy.states[0].cycle  # not during the baseline
    assert first.details == {"nozzle": "0", "dx_um": 1.5, "dy_um": -0.5, "dz_um": 0.0,
                             "d_drive_V": 0.1}
    assert first.message.startswith("nozzle 0: correct by dx +1.50 µm, dy -0.50 µm")
    # the sample of the cycle that proposed it had the old offset; every later one the new
    assert samples[FIRST_CALL].offset_x_um == 0.0
    later = [samples[c] for c in range(FIRST_CALL + 1, second.cycle + 1)]
    assert {(s.offset_x_um, s.offset_y_um, s.drive_offset_V) for s in later} == {(1.5, -0.5, 0.1)}
    last = samples[max(samples)]
    assert (last.offset_x_um, last.offset_y_um, last.drive_offset_V) == pytest.approx(
        (3.0, -1.0, 0.2))
    assert policy.states[1].offset_um == (1.5, -0.5)  # the state says what is in effect
    assert policy.states[1].drive_offset_V == pytest.approx(0.1)


@pytest.mark.parametrize("settle", [0, 2, 4])
def test_settle_cycles_are_left_out_after_a_correction(settle):
    # a correction at the first call, none at the second: subgroups of N cycles close N apart,
    # except the one after the correction, which starts `settle` cycles late
    policy = ScriptedPolicy([CorrectionProposal(dx_um=0.0, dy_um=0.0, d_drive_V=0.01)])
    wild = set(range(FIRST_CALL + 1, FIRST_CALL + 1 + settle))  # the printer is applying it
    process, samples, events = run_with(
        policy, FIRST_CALL + 3 * N + settle + 1, np.random.default_rng(7),
        x=lambda c: 100.0 if c in wild else 0.0, settle_cycles=settle)
    cycles = [s.cycle for s in policy.states]
    assert cycles[:3] == [FIRST_CALL, FIRST_CALL + settle + N, FIRST_CALL + settle + 2 * N]
    assert abs(policy.states[1].error_um[0]) < 1.0  # the 100 µm cycles are not in it
    assert policy.states[1].cycles == N
    # while settling, droplets are still measured, but get no tolerance verdict: a correction
    # applied between a cycle's two droplets bends its velocity, and so its landing point
    assert all(samples[c] is not None for c in wild)
    assert not of_kind(events, EventKind.OUT_OF_TOLERANCE)


def test_the_state_a_policy_gets():
    rng = np.random.default_rng(8)
    policy = ScriptedPolicy()
    process = NozzleProcess(section(target_speed_m_s=0.99), policy)
    noisy(process, BASELINE_CYCLES, rng)
    target = process.target_um
    # a subgroup of N landed droplets known exactly, with one missing and two no-frame cycles
    xs = np.array([1.0, 2.0, 0.5, 1.5, 3.0])
    speeds = np.array([1.0, 1.01, 0.995, 1.0, 1.02])
    c = BASELINE_CYCLES
    for i, (x, v) in enumerate(zip(xs, speeds)):
        jet(process, c, target[0] + x, target[1] - 1.0, v)
        c += 1
        if i == 1:
            jet(process, c, status=MISSING)
            jet(process, c + 1, status=DropletStatus.NO_FRAME)
            jet(process, c + 2, status=DropletStatus.NO_FRAME)
            # the first droplet seen, the second not: no velocity, yet the nozzle jetted
            droplets, _ = cycle_droplets(c + 3, [target[0], target[1], -400.0], [0, 0, -1.0])
            droplets[1] = Droplet(c + 3, 0, 0.0, D2, DropletStatus.UNDETECTED)
            assert process.observe(droplets, None, c + 3, 0.0) == (None, [])
            c += 4
    (state,) = policy.states
    assert state.cycle == c - 1 and state.nozzle == "0" and state.cycles == N
    assert state.error_um == pytest.approx((xs.mean(), -1.0))
    assert state.error_std_um[0] == pytest.approx(xs.std(ddof=1))
    assert state.error_std_um[1] == pytest.approx(0.0, abs=1e-9)
    assert state.speed_error_m_s == pytest.approx(speeds.mean() - 0.99)  # the configured target
    assert state.speed_std_m_s == pytest.approx(speeds.std(ddof=1))
    assert state.missing_fraction == pytest.approx(1 / 6)  # only the missing droplet counts
    assert state.offset_um == (0.0, 0.0) and state.drive_offset_V == 0.0
    # x rose by 0.5 µm per droplet on average: the least-squares slope
    assert state.trend_um_per_cycle[0] == pytest.approx(np.polyfit(np.arange(N), xs, 1)[0])
    assert "landing_x" in state.signals and "landing_y" in state.signals


# a baseline of 20 subgroups and 4σ EWMA limits: charts that hardly ever false-alarm
QUIET = {"baseline_subgroups": 20, "chart": "ewma", "ewma_lambda": 0.2, "ewma_width": 4.0}
QUIET_FIRST_CALL = N * 20 + N - 1


def test_the_policy_gets_the_measured_error_the_drift_chart_the_nozzles_own():
    # The policy moves the head −3 µm once; the plant's landing moves with it. The policy sees
    # the measured error, −3 µm; the landing chart sees the nozzle itself, which has not moved.
    policy = ScriptedPolicy([CorrectionProposal(dx_um=-3.0)])
    process, samples, events = run_with(policy, QUIET_FIRST_CALL + 20 * N,
                                        np.random.default_rng(9), **QUIET)
    later = policy.states[1:]
    assert len(later) >= 15
    assert all(s.error_um[0] == pytest.approx(-3.0, abs=0.6) for s in later)
    assert all(s.offset_um == (-3.0, 0.0) for s in later)
    assert all("landing_x" not in s.signals for s in later)
    assert not of_kind(events, EventKind.PROCESS_DRIFT, quantity="landing_x")
    landed = [s for c, s in samples.items() if c > QUIET_FIRST_CALL + 2]
    assert np.mean([s.error_x_um for s in landed]) == pytest.approx(-3.0, abs=0.2)


def test_an_offset_that_does_not_move_the_landing_is_seen_by_the_drift_chart():
    # the same −3 µm step on a printer that ignores it: the landing point stays, so the
    # nozzle's own landing (error minus offset) moved +3 µm, and the chart says so
    policy = ScriptedPolicy([CorrectionProposal(dx_um=-3.0)])
    _, _, events = run_with(policy, QUIET_FIRST_CALL + 20 * N, np.random.default_rng(9),
                            plant_offset=False, **QUIET)
    drift = of_kind(events, EventKind.PROCESS_DRIFT, quantity="landing_x")
    assert len(drift) == 1 and drift[0].details["mean"] == pytest.approx(3.0, abs=0.5)


def test_correction_limit_once_while_beyond_and_again_after_it_cleared():
    beyond = CorrectionProposal(beyond=("landing x",), message="the x offset is at its limit")
    step_beyond = CorrectionProposal(dx_um=0.5, beyond=("landing x", "speed"))
    fine = CorrectionProposal()
    policy = ScriptedPolicy([beyond, step_beyond, beyond, fine, None, step_beyond, beyond],
                            then=fine)
    _, _, events = run_with(policy, FIRST_CALL + 12 * N + 10, np.random.default_rng(10))
    calls = [s.cycle for s in policy.states]
    limits = of_kind(events, EventKind.CORRECTION_LIMIT)
    assert [e.cycle for e in limits] == [calls[0], calls[5]]
    assert limits[0].details["beyond"] == ["landing x"]
    assert "landing x" in limits[0].message and "operator" in limits[0].message
    assert "the x offset is at its limit" in limits[0].message
    assert limits[1].details["beyond"] == ["landing x", "speed"]
    assert set(limits[0].details) >= {"error_um", "speed_error_m_s", "offset_um",
                                      "drive_offset_V", "nozzle"}
    # a zero step is no correction; the steps that came with `beyond` are
    assert [e.cycle for e in of_kind(events, EventKind.CORRECTION)] == [calls[1], calls[5]]


def test_no_correction_is_proposed_while_the_last_is_in_flight():
    # anti-windup: while a target has not taken the last correction (a link down), the policy
    # is not asked for more; once taken, settle_cycles start again and a fresh subgroup
    policy = ScriptedPolicy(then=CorrectionProposal(dx_um=0.1))
    process = NozzleProcess(section(settle_cycles=2), policy)
    rng = np.random.default_rng(16)
    release = FIRST_CALL + 40  # 40 cycles (8 subgroups' worth) in flight
    for c in range(release + 3 * N):
        in_flight = 1 if FIRST_CALL < c < release else 0
        x = 100.0 if c in (release, release + 1) else rng.normal(0.0, 0.3)  # while settling
        process.observe(*cycle_droplets(c, [x, 0.0, -400.0], [0.0, 0.0, -1.0]), c, float(c),
                        corrections_in_flight=in_flight)
    cycles = [s.cycle for s in policy.states]
    assert cycles[:2] == [FIRST_CALL, release + 2 + N - 1]
    assert abs(policy.states[1].error_um[0]) < 1.0  # the settle cycles are left out


def test_without_a_policy_nothing_is_corrected():
    process = NozzleProcess(section())
    _, events = noisy(process, BASELINE_CYCLES + 400, np.random.default_rng(11),
                      x=lambda c: 0.05 * c)
    assert not of_kind(events, EventKind.CORRECTION)
    assert not of_kind(events, EventKind.CORRECTION_LIMIT)
    assert process.offset_um == [0.0, 0.0] and process.drive_offset_V == 0.0


# -- the closed loop with the default policy on a simulated plant ----------------------------------


class RecordingPolicy:
    """The real policy, with what it was given and what it answered kept."""

    def __init__(self, policy):
        self.policy, self.states, self.proposals = policy, [], []

    def propose(self, state):
        p = self.policy.propose(state)
        self.states.append(state)
        self.proposals.append(p)
        return p


class Printer:
    """The plant: a nozzle at NOZZLE_UM whose droplet is displaced by drift(c) plus the head
    offset the printer applied, falling at 1.0 + 0.05·(unwanted drive step + applied drive
    change) m/s; it applies each correction event as it comes (from the next cycle on)."""

    def __init__(self, rng, drift=lambda c: (0.0, 0.0), drive_step_V=0.0, step_at=None,
                 speed_per_volt_m_s=0.05, sigma_um=0.3, speed_sigma_m_s=0.002):
        self.rng, self.drift = rng, drift
        self.drive_step_V, self.step_at = drive_step_V, step_at
        self.k, self.sigma, self.speed_sigma = speed_per_volt_m_s, sigma_um, speed_sigma_m_s
        self.offset = np.zeros(2)
        self.drive_V = 0.0
        self.peak = np.zeros(3)  # the largest |offset x|, |offset y|, |drive change| applied

    def run(self, process, cycles):
        samples, events = {}, []
        for c in range(cycles):
            step = self.drive_step_V if self.step_at is not None and c >= self.step_at else 0.0
            speed = 1.0 + self.k * (step + self.drive_V) + self.rng.normal(0, self.speed_sigma)
            dx, dy = np.asarray(self.drift(c)) + self.offset + self.rng.normal(0, self.sigma, 2)
            s, e = jet(process, c, dx, dy, speed, self.rng.normal(0, 2e-4),
                       self.rng.normal(0, 2e-4))
            for event in of_kind(e, EventKind.CORRECTION):
                self.offset += (event.details["dx_um"], event.details["dy_um"])
                self.drive_V += event.details["d_drive_V"]
                self.peak = np.maximum(self.peak, [*np.abs(self.offset), abs(self.drive_V)])
                process.take_correction(tuple(self.offset), self.drive_V)  # confirmed
            samples[c] = s
            events += e
        return samples, events


# The speed's deadband and hysteresis given here: 5.5 and 2.8 σ of the plant's subgroup mean
# speed (σ 0.002/√5 m/s), so that noise alone does not move the drive whatever the defaults.
SPEED_BAND = {"speed_deadband_m_s": 0.005, "speed_hysteresis_m_s": 0.0025}


def closed_loop(printer, cycles, closed=True, process_options=None, **policy_options):
    settings = IntegralSettings(**{**SPEED_BAND, **policy_options})
    policy = RecordingPolicy(IntegralPolicy(settings)) if closed else None
    process = NozzleProcess(section(**(process_options or {})), policy)
    samples, events = printer.run(process, cycles)
    return settings, policy, process, samples, events


def mean_error(samples, cycles):
    landed = [samples[c] for c in cycles if samples[c] is not None]
    return np.mean([[s.error_x_um, s.error_y_um] for s in landed], axis=0)


def assert_within_limits(settings, events, process, printer):
    corrections = of_kind(events, EventKind.CORRECTION)
    for e in corrections:
        d = e.details
        assert abs(d["dx_um"]) <= settings.max_step_um + 1e-9
        assert abs(d["dy_um"]) <= settings.max_step_um + 1e-9
        assert abs(d["d_drive_V"]) <= settings.max_step_V + 1e-9
    assert printer.peak[0] <= settings.max_offset_um + 1e-9
    assert printer.peak[1] <= settings.max_offset_um + 1e-9
    assert printer.peak[2] <= settings.max_offset_V + 1e-9
    # the printer applied exactly what the events said was in effect
    assert tuple(printer.offset) == pytest.approx(tuple(process.offset_um), abs=1e-9)
    assert printer.drive_V == pytest.approx(process.drive_offset_V, abs=1e-9)
    return corrections


def test_the_closed_loop_holds_a_drifting_nozzle_on_target_the_open_loop_does_not():
    cycles = BASELINE_CYCLES + 1500

    def drift(c):
        t = max(0, c - BASELINE_CYCLES)
        return 0.02 * t, -0.01 * t

    tail = range(cycles - 500, cycles)
    _, _, _, open_samples, open_events = closed_loop(Printer(np.random.default_rng(12), drift),
                                                     cycles, closed=False)
    assert mean_error(open_samples, tail)[0] > 10.0  # the tolerance: 20–30 µm off by the end
    assert of_kind(open_events, EventKind.OUT_OF_TOLERANCE)
    printer = Printer(np.random.default_rng(12), drift)
    settings, policy, process, samples, events = closed_loop(printer, cycles, max_step_um=1.0)
    assert np.all(np.abs(mean_error(samples, tail)) < 1.5)
    assert np.all(np.abs(mean_error(samples, range(BASELINE_CYCLES, cycles))) < 1.5)
    assert not of_kind(events, EventKind.OUT_OF_TOLERANCE)
    corrections = assert_within_limits(settings, events, process, printer)
    assert len(corrections) > 20
    # against a one-signed drift the offset only ever moves one way per axis
    assert all(e.details["dx_um"] <= 0 and e.details["dy_um"] >= 0 for e in corrections)
    assert process.offset_um[0] == pytest.approx(-30.0, abs=2.0)
    # the drift chart still tells the operator the nozzle drifts, though its droplets land
    assert of_kind(events, EventKind.PROCESS_DRIFT, quantity="landing_x")


def test_the_closed_loop_follows_a_landing_step_without_overshoot_or_oscillation():
    cycles, at = BASELINE_CYCLES + 600, BASELINE_CYCLES + 50
    drift = lambda c: (8.0 if c >= at else 0.0, 0.0)  # noqa: E731 — the nozzle is knocked
    printer = Printer(np.random.default_rng(13), drift)
    settings, policy, process, samples, events = closed_loop(printer, cycles, max_step_um=2.0)
    corrections = assert_within_limits(settings, events, process, printer)
    steps = [e.details["dx_um"] for e in corrections]
    assert steps and all(s < 0 for s in steps)  # one direction only: no overshoot to undo
    assert min(steps) == pytest.approx(-2.0)  # the rate limit bit (gain 0.5 wants −4)
    errors = [s.error_um[0] for s in policy.states if s.cycle > at]  # subgroup means
    assert errors[0] > 5.0
    # never pushed past the target: every mean error outside the deadband is on the step's
    # side; once in, it stays in on average (what is left is the deadband's, and noise)
    assert all(e > 0 for e in errors if abs(e) > settings.deadband_um)
    assert abs(np.mean(errors[10:])) < settings.deadband_um
    assert np.all(np.abs(mean_error(samples, range(at + 200, cycles))) < 1.0)
    assert process.offset_um[0] == pytest.approx(-8.0, abs=1.0)


@pytest.mark.parametrize("hold", [True, False])
def test_the_closed_loop_corrects_a_drive_step_of_a_scanning_head(hold):
    # The driver sags 1.5 V: the droplet slows by 0.075 m/s and, carried along the 200 mm/s
    # scan for longer, lands ~16 µm further along X.
    cycles, at = BASELINE_CYCLES + 800, BASELINE_CYCLES + 50
    options = {"scan_velocity_mm_s": (200.0, 0.0)}
    tail = range(cycles - 300, cycles)
    _, _, _, open_samples, _ = closed_loop(
        Printer(np.random.default_rng(14), drive_step_V=-1.5, step_at=at), cycles, closed=False,
        process_options=options)
    assert mean_error(open_samples, tail)[0] > 10.0
    printer = Printer(np.random.default_rng(14), drive_step_V=-1.5, step_at=at)
    settings, policy, process, samples, events = closed_loop(
        printer, cycles, process_options=options, speed_gain=0.8,
        hold_offset_while_speed_corrects=hold)
    assert np.all(np.abs(mean_error(samples, tail)) < 1.5)
    assert process.drive_offset_V == pytest.approx(1.5, abs=0.15)
    corrections = assert_within_limits(settings, events, process, printer)
    drive_steps = [e.details["d_drive_V"] for e in corrections if e.details["d_drive_V"]]
    assert drive_steps[0] == pytest.approx(0.5)  # the rate limit bit: 0.8 × 1.5 V wanted
    assert all(s > 0 for s in drive_steps)  # up only: no overshoot, no oscillation
    speed_errors = [s.speed_error_m_s for s in policy.states if s.cycle > at]
    assert max(speed_errors) < settings.speed_deadband_m_s  # never overshot past the band
    if hold:  # the offset waits for the voltage, so it never chases the speed's landing error
        assert all(e.details["dx_um"] == 0.0 for e in corrections if e.details["d_drive_V"])
        assert process.offset_um[0] == pytest.approx(0.0, abs=1.5)


def test_the_closed_loop_alarms_once_when_the_drift_outruns_the_clamp():
    cycles = BASELINE_CYCLES + 1000
    drift = lambda c: (0.02 * max(0, c - BASELINE_CYCLES), 0.0)  # noqa: E731 — 20 µm
    printer = Printer(np.random.default_rng(15), drift)
    settings, policy, process, samples, events = closed_loop(printer, cycles, max_offset_um=5.0)
    assert_within_limits(settings, events, process, printer)
    assert process.offset_um[0] == pytest.approx(-5.0)
    limits = of_kind(events, EventKind.CORRECTION_LIMIT)
    assert limits and all(e.details["beyond"] == ["landing x"] for e in limits)
    # raised when the policy's `beyond` becomes non-empty, and not again while it stays so
    # (near the clamp the error may dip into the deadband once, which clears it)
    became = [s.cycle for k, (s, p) in enumerate(zip(policy.states, policy.proposals))
              if p.beyond and (k == 0 or not policy.proposals[k - 1].beyond)]
    assert [e.cycle for e in limits] == became
    assert len(limits) <= 3
    # once the drift has clearly outrun the clamp, the alarm stands: nothing new after that
    outrun = min(s.cycle for s in policy.states if s.error_um[0] > 3 * settings.deadband_um)
    assert all(e.cycle < outrun for e in limits)
    # it alarms when the clamp first stops a step: the landing is still within tolerance then
    assert samples[limits[0].cycle].error_x_um < 10.0
    assert of_kind(events, EventKind.OUT_OF_TOLERANCE)  # it could not be held beyond that


def test_the_clamp_alarms_once_even_when_the_drive_corrects_meanwhile():
    # (a held offset used to drop 'landing x' from `beyond`, and the clamp alarmed again)
    cycles, at = BASELINE_CYCLES + 1000, BASELINE_CYCLES + 600
    drift = lambda c: (0.02 * max(0, c - BASELINE_CYCLES), 0.0)  # noqa: E731 — 20 µm
    printer = Printer(np.random.default_rng(15), drift, drive_step_V=-0.5, step_at=at)
    _, policy, process, _, events = closed_loop(printer, cycles, max_offset_um=5.0)
    assert process.offset_um[0] == pytest.approx(-5.0)  # clamped: 12 µm of drift by the step
    assert process.drive_offset_V == pytest.approx(0.5, abs=0.1)  # the drive was corrected
    assert any(p.d_drive_V for s, p in zip(policy.states, policy.proposals) if s.cycle > at)
    limits = of_kind(events, EventKind.CORRECTION_LIMIT)
    assert limits and all(e.details["beyond"] == ["landing x"] for e in limits)
    assert all(e.cycle < at for e in limits)  # the speed's correction did not re-raise it
    # while the offset is held, the proposals still say the clamp stops it
    held = [p for s, p in zip(policy.states, policy.proposals) if s.cycle > at and p.d_drive_V]
    assert held and all(p.beyond == ("landing x",) for p in held)
