"""Landing prediction on known ballistic geometry: straight flight, gravity in closed form, drag
against an independent ODE solver, and the propagated uncertainty against Monte Carlo."""

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from dropwatch.process.landing import LandingError, land_one, predict_landing, stokes_tau_us


def test_without_gravity_or_drag_a_droplet_flies_straight_to_the_plane():
    L = predict_landing([10.0, -5.0, 1000.0], [0.02, -0.01, -1.0], 0.0, gravity_m_s2=0.0)
    assert float(L.flight_us) == pytest.approx(1000.0)  # 1 mm at 1 m/s = 1 µm/µs
    assert (float(L.x_um), float(L.y_um)) == pytest.approx((30.0, -15.0))
    assert L.impact_velocity_m_s == pytest.approx([0.02, -0.01, -1.0])


def test_gravity_matches_the_closed_form_and_a_batch_matches_one_at_a_time():
    g = 9.80665e-6  # µm/µs²
    h, vz, vx = 1000.0, -1.0, 0.05
    t = (vz + np.sqrt(vz * vz + 2 * g * h)) / g  # z0 + vz t − g t²/2 = 0, the positive root
    L = predict_landing([0.0, 0.0, h], [vx, 0.0, vz], 0.0)
    assert float(L.flight_us) == pytest.approx(t, rel=1e-12)
    assert float(L.x_um) == pytest.approx(vx * t, rel=1e-12)
    assert L.impact_velocity_m_s[2] == pytest.approx(vz - g * t, rel=1e-12)
    rng = np.random.default_rng(0)
    pos = np.c_[rng.uniform(-50, 50, (20, 2)), rng.uniform(500, 1500, 20)]
    vel = np.c_[rng.uniform(-0.05, 0.05, (20, 2)), rng.uniform(-3, -0.5, 20)]
    batch = predict_landing(pos, vel, 0.0)
    for i in range(20):
        one = predict_landing(pos[i], vel[i], 0.0)
        assert float(one.x_um) == pytest.approx(batch.x_um[i], rel=1e-12)
        assert float(one.flight_us) == pytest.approx(batch.flight_us[i], rel=1e-12)


@pytest.mark.parametrize("diameter_um", [20.0, 50.0, 100.0])
def test_stokes_drag_matches_an_ode_solver(diameter_um):
    tau = stokes_tau_us(diameter_um)
    g = 9.80665e-6
    r0, v0 = np.array([3.0, -2.0, 1200.0]), np.array([0.08, 0.03, -1.5])  # µm, µm/µs

    def rhs(t, s):
        v = s[3:]
        return np.r_[v, -v / tau + np.array([0.0, 0.0, -g])]

    def hit(t, s):
        return s[2]
    hit.terminal = True
    sol = solve_ivp(rhs, (0, 1e5), np.r_[r0, v0], events=hit, rtol=1e-11, atol=1e-12)
    t_ref, s_ref = sol.t_events[0][0], sol.y_events[0][0]
    L = predict_landing(r0, v0, 0.0, drag_tau_us=tau)
    assert float(L.flight_us) == pytest.approx(t_ref, rel=1e-8)
    assert (float(L.x_um), float(L.y_um)) == pytest.approx((s_ref[0], s_ref[1]), abs=1e-6)
    assert L.impact_velocity_m_s == pytest.approx(s_ref[3:], rel=1e-7)
    # drag slows it, so it flies longer than without
    assert float(L.flight_us) > float(predict_landing(r0, v0, 0.0).flight_us)


def test_a_50_um_water_droplet_relaxes_in_about_8_ms():
    assert stokes_tau_us(50.0) == pytest.approx(997 * (50e-6) ** 2 / (18 * 1.81e-5) * 1e6)
    assert 7000 < stokes_tau_us(50.0) < 8000


def test_propagated_uncertainty_matches_monte_carlo():
    rng = np.random.default_rng(1)
    r0, v0 = np.array([0.0, 0.0, 1000.0]), np.array([0.02, -0.01, -1.2])
    A = np.array([0.3, 0.3, 0.3, 0.002, 0.002, 0.01])[:, None] * rng.normal(size=(6, 6)) / 6 ** 0.5
    cov = A @ A.T  # correlated position and velocity errors: σ ~0.3 µm and ~0.2–1 % (µm, m/s)
    tau = stokes_tau_us(50.0)
    L = predict_landing(r0, v0, 0.0, drag_tau_us=tau, covariance=cov)
    draws = rng.multivariate_normal(np.r_[r0, v0], cov, size=40_000)
    mc = predict_landing(draws[:, :3], draws[:, 3:], 0.0, drag_tau_us=tau)
    empirical = np.cov(np.stack([mc.x_um, mc.y_um]))
    assert np.allclose(L.covariance_um2, empirical, rtol=0.05, atol=0.02 * empirical.max())
    assert L.sigma_um == pytest.approx(np.sqrt(np.diag(empirical)), rel=0.03)


def test_a_droplet_that_cannot_land_is_named():
    with pytest.raises(LandingError, match=r"droplet 1 cannot land on z = 0 µm: at z = -5 µm"):
        predict_landing([[0, 0, 100.0], [0, 0, -5.0]], [[0, 0, -1.0], [0, 0, -1.0]], 0.0)
    with pytest.raises(LandingError, match="cannot land"):  # rising, and nothing brings it back
        predict_landing([0, 0, 100.0], [0, 0, 1.0], 0.0, gravity_m_s2=0.0)
    with pytest.raises(LandingError, match="drag_tau_us must be positive"):
        predict_landing([0, 0, 100.0], [0, 0, -1.0], 0.0, drag_tau_us=0.0)


@pytest.mark.parametrize("drag", [False, True])
def test_the_loops_scalar_landing_is_the_array_landing(drag):
    rng = np.random.default_rng(7)
    tau = stokes_tau_us(60.0) if drag else None
    p = rng.normal([0, 0, -400], [50, 50, 100], size=(200, 3))
    v = rng.normal([0.01, 0, -1.0], [0.01, 0.01, 0.3], size=(200, 3))
    batch = predict_landing(p, v, -1000.0, drag_tau_us=tau)
    one = np.array([land_one(pi, vi, -1000.0, drag_tau_us=tau) for pi, vi in zip(p, v)])
    assert np.allclose(one, np.stack([batch.x_um, batch.y_um, batch.flight_us], axis=-1),
                       rtol=0, atol=1e-9)


def test_the_scalar_landing_says_none_where_the_array_one_raises():
    assert land_one([0, 0, -5.0], [0, 0, -1.0], 0.0) is None  # below the substrate already
    assert land_one([0, 0, 100.0], [0, 0, 1.0], 0.0, gravity_m_s2=0.0) is None  # rising away
    assert land_one([0, 0, 0.0], [0, 0, -1.0], 0.0) == (0.0, 0.0, 0.0)  # on it: lands here
