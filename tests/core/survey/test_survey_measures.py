"""Per-nozzle measures (dropwatch.survey.nozzle_measures) from cycles whose droplets fly a known
velocity: speed, angles, landing offset against an independent ballistic flight, jetting
fraction with lost and ambiguous frames counted neither way, volume and satellites."""

import math

import numpy as np
import pytest

from dropwatch.survey.nozzle_measures import CycleSample, measure_nozzle

D1, D2 = 400.0, 700.0
G_UM_US2 = 9.80665e-6  # µm/µs²


def flight(tip, v_m_s, t_us):
    """A droplet's position t µs after leaving ``tip`` at v (m/s = µm/µs), under gravity."""
    v = np.asarray(v_m_s, float)
    return np.asarray(tip, float) + v * t_us - np.array([0, 0, 0.5 * G_UM_US2 * t_us ** 2])


def cycles(tip, v_m_s, n, **kw):
    return [CycleSample(i, "ok", "ok", tuple(flight(tip, v_m_s, D1)),
                        tuple(flight(tip, v_m_s, D2)), **kw) for i in range(n)]


def test_speed_and_angles_are_the_flight_s():
    v = (0.01, -0.02, -1.0)
    m = measure_nozzle("A1", 1, cycles((0, 0, 0), v, 4), (0, 0, 0), (D1, D2), 1000.0)
    # the two-delay velocity of a flight under gravity is its velocity at mid-interval
    vz_mid = v[2] - G_UM_US2 * (D1 + D2) / 2
    assert m.speed_m_s == pytest.approx(math.hypot(v[0], v[1], vz_mid), rel=1e-9)
    assert m.angle_x_deg == pytest.approx(math.degrees(math.atan2(v[0], -vz_mid)), rel=1e-9)
    assert m.angle_y_deg == pytest.approx(math.degrees(math.atan2(v[1], -vz_mid)), rel=1e-9)
    assert m.velocities == 4 and m.speed_sigma_m_s == pytest.approx(0.0, abs=1e-12)


def test_landing_offset_is_from_the_nominal_position_at_the_standoff_below_the_tip():
    """The tip is found from the droplets (traced back), not taken from the nominal position:
    in the calibration's frame the two differ in height by the flight to the calibration
    delay (here 400 µm)."""
    tip, v, standoff = np.array([100.0, 50.0, 410.0]), (0.02, 0.01, -1.0), 1000.0
    nominal = tip - np.array([0.0, 0.0, 400.0])
    m = measure_nozzle("A1", 1, cycles(tip, v, 3), nominal, (D1, D2), standoff)
    # independent: the time the flight takes from the tip to standoff below it
    t = np.roots([0.5 * G_UM_US2, -v[2], -standoff])
    t = float(t[t > 0][0])
    landed = flight(tip, v, t)
    # the two-delay velocity is the flight's at mid-interval, 150 µs of gravity (1.5e-3 m/s)
    # faster downward than at the first droplet it is flown from, and the tip traced with it
    # g·D1·D2/2 = 1.4 µm high: both shorten the flight, by 0.044 µm along x and half that along
    # y here (the method's bias under gravity, 0.2 %)
    assert m.landing_offset_x_um == pytest.approx(landed[0] - tip[0], abs=0.05)
    assert m.landing_offset_y_um == pytest.approx(landed[1] - tip[1], abs=0.025)
    assert m.landing_offset_x_um == pytest.approx(20.0, rel=0.01)  # 1 ms of flight at 0.02


def test_jetting_fraction_counts_only_the_cycles_that_could_tell():
    ok = cycles((0, 0, 0), (0, 0, -1.0), 6)
    samples = ok + [CycleSample(10, "missing", "missing"), CycleSample(11, "missing", "missing"),
                    CycleSample(12, "lost", "lost"), CycleSample(13, "ambiguous", "missing"),
                    CycleSample(14, "ok", "missing", (0.0, 0.0, -400.0), None)]
    m = measure_nozzle("A1", 1, samples, (0, 0, 0), (D1, D2), 1000.0)
    assert (m.cycles, m.jetted, m.missed) == (11, 7, 2)
    assert m.jetting_fraction == pytest.approx(7 / 9)
    assert m.velocities == 6  # the cycle with one droplet jetted but has no velocity


def test_a_dead_nozzle_has_no_speed_and_none_jetting():
    m = measure_nozzle("A1", 1, [CycleSample(i, "missing", "missing") for i in range(5)],
                       (0, 0, 0), (D1, D2), 1000.0)
    assert m.jetting_fraction == 0.0 and math.isnan(m.speed_m_s) and math.isnan(m.volume_pl)


def test_volume_and_satellites_are_means_over_the_cycles_that_have_them():
    samples = [CycleSample(0, "ok", "ok", (0, 0, -400.0), (0, 0, -700.0), 10.0, 0),
               CycleSample(1, "ok", "ok", (0, 0, -400.0), (0, 0, -700.0), 12.0, 2),
               CycleSample(2, "ok", "ok", (0, 0, -400.0), (0, 0, -700.0))]
    m = measure_nozzle("A1", 1, samples, (0, 0, 0), (D1, D2), 1000.0)
    assert (m.sized, m.volume_pl) == (2, pytest.approx(11.0))
    assert m.volume_sigma_pl == pytest.approx(math.sqrt(2.0))
    assert m.satellites_per_droplet == pytest.approx(1.0)


def test_a_sample_survives_its_json_round_trip():
    s = CycleSample(3, "ok", "missing", (1.0, 2.0, 3.0), None, math.nan, 1)
    back = CycleSample.from_json(s.to_json())
    assert back.first_um == s.first_um and back.second_um is None and math.isnan(back.volume_pl)
    assert (back.cycle, back.first_status, back.second_status, back.satellites) == (3, "ok",
                                                                                    "missing", 1)
