"""Where a droplet lands: its flight from a measured position and velocity to the substrate, and
the landing point's uncertainty. Pure functions of arrays (…×3 broadcasts: a batch of droplets).

Coordinates are the stage's, µm, with z up: droplets fall toward −z, and the substrate is the
plane z = ``substrate_z_um``. The flight is ballistic under gravity along −z, with optional
Stokes drag of a sphere in still air, whose velocity relaxes to the terminal velocity with the
time constant τ (:func:`stokes_tau_us`):

    v(t) = v_T + (v₀ − v_T)·e^(−t/τ),   v_T = −g·τ·ẑ
    r(t) = r₀ + v_T·t + (v₀ − v_T)·τ·(1 − e^(−t/τ))

and without drag (τ → ∞) r(t) = r₀ + v₀·t − ½·g·t²·ẑ. Over a 1 mm stand-off at 1 m/s gravity
shortens the flight by ~0.5 % and drag slows a 50 µm water droplet by ~12 % (τ ≈ 7.7 ms): both
change the flight time, and so how far a droplet's sideways velocity carries it.

The uncertainty is first order: the 6×6 covariance of (position µm, velocity m/s) through the
Jacobian of the landing point, taken by central differences of the same flight.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from dropwatch.types import Velocity
from dropwatch.units import (m_s2_to_um_per_us2, m_s_to_um_per_us, s_to_us, um_per_us_to_m_s,
                             um_to_m)

STANDARD_GRAVITY_M_S2 = 9.80665
WATER_DENSITY_KG_M3 = 997.0
AIR_VISCOSITY_PA_S = 1.81e-5  # dry air at 20 °C
NEWTON_ITERATIONS = 30


class LandingError(ValueError):
    """A droplet that cannot land: below the substrate already, or flying away from it."""


@dataclass(frozen=True)
class Landing:
    """Where droplets land (arrays over the batch's shape): the point on the substrate (µm), the
    flight time from the measured position (µs), the velocity at impact (m/s), and, when the
    measurement's covariance was given, the landing point's 2×2 covariance (µm²)."""

    x_um: np.ndarray
    y_um: np.ndarray
    flight_us: np.ndarray
    impact_velocity_m_s: np.ndarray
    covariance_um2: np.ndarray | None = None

    @property
    def sigma_um(self) -> np.ndarray | None:
        """The landing point's standard deviation along x and y (…×2, µm)."""
        if self.covariance_um2 is None:
            return None
        return np.sqrt(np.stack([self.covariance_um2[..., 0, 0],
                                 self.covariance_um2[..., 1, 1]], axis=-1))


def stokes_tau_us(diameter_um: float, density_kg_m3: float = WATER_DENSITY_KG_M3,
                  air_viscosity_pa_s: float = AIR_VISCOSITY_PA_S) -> float:
    """The velocity relaxation time of a sphere in air under Stokes drag, τ = ρ·d² / (18·μ), µs
    (valid at the small Reynolds numbers of inkjet droplets: ~3 for 50 µm at 1 m/s)."""
    d_m = um_to_m(float(diameter_um))
    return s_to_us(density_kg_m3 * d_m * d_m / (18.0 * air_viscosity_pa_s))


def _flight(z_um, vz_um_us, substrate_z_um, g_um_us2, tau_us):
    """The flight time (µs) from height z to the substrate, and e^(−t/τ) (1 without drag)."""
    h = z_um - substrate_z_um
    with np.errstate(divide="ignore", invalid="ignore"):
        root = np.sqrt(vz_um_us * vz_um_us + 2.0 * g_um_us2 * h)
        t = 2.0 * h / (root - vz_um_us)  # the ballistic root, written stably for small g
    if tau_us is None:
        return t, np.ones_like(t)
    # with drag: Newton on z(t) − substrate from the ballistic time (z(t) is smooth and, for a
    # falling droplet, monotonic: a few steps converge to machine precision)
    v_term = -g_um_us2 * tau_us
    for _ in range(NEWTON_ITERATIONS):
        e = np.exp(-t / tau_us)
        f = h + v_term * t + (vz_um_us - v_term) * tau_us * (1.0 - e)
        df = v_term + (vz_um_us - v_term) * e
        step = f / df
        t = t - step
        if not np.any(np.abs(step) > 1e-9 * np.maximum(np.abs(t), 1.0)):
            break
    return t, np.exp(-t / tau_us)


def _land(state, substrate_z_um, g_um_us2, tau_us):
    """(x, y, t, vx, vy, vz) at the substrate for states (…×6: position µm, velocity µm/µs)."""
    x, y, z, vx, vy, vz = np.moveaxis(state, -1, 0)
    with np.errstate(invalid="ignore", over="ignore"):  # a droplet that cannot land: NaN/∞
        return _landed(x, y, z, vx, vy, vz, substrate_z_um, g_um_us2, tau_us)


def _landed(x, y, z, vx, vy, vz, substrate_z_um, g_um_us2, tau_us):
    t, e = _flight(z, vz, substrate_z_um, g_um_us2, tau_us)
    if tau_us is None:
        lx, ly = x + vx * t, y + vy * t
        wx, wy, wz = vx, vy, vz - g_um_us2 * t
    else:
        reach = tau_us * (1.0 - e)
        lx, ly = x + vx * reach, y + vy * reach
        v_term = -g_um_us2 * tau_us
        wx, wy, wz = vx * e, vy * e, v_term + (vz - v_term) * e
    return np.stack([lx, ly, t, wx, wy, wz], axis=-1)


def predict_landing(position_um, velocity_m_s, substrate_z_um: float, *,
                    drag_tau_us: float | None = None,
                    gravity_m_s2: float = STANDARD_GRAVITY_M_S2,
                    covariance=None) -> Landing:
    """Where droplets at ``position_um`` (…×3) moving at ``velocity_m_s`` (…×3) land on the
    plane z = ``substrate_z_um``, with Stokes drag of relaxation time ``drag_tau_us``
    (:func:`stokes_tau_us`; None: none). ``covariance``: the measurement's 6×6 covariance of
    (x, y, z µm, vx, vy, vz m/s), one for all droplets or one per droplet (…×6×6); the landing
    point's covariance is then propagated to first order.

    Raises :class:`LandingError` naming the first droplet that is below the substrate or would
    never reach it."""
    p = np.asarray(position_um, dtype=float)
    v = m_s_to_um_per_us(np.asarray(velocity_m_s, dtype=float))
    p, v = np.broadcast_arrays(p, v)
    if p.shape[-1:] != (3,):
        raise LandingError(f"positions and velocities must end in 3 coordinates, got "
                           f"{p.shape}")
    if drag_tau_us is not None and not drag_tau_us > 0:
        raise LandingError(f"drag_tau_us must be positive (or None), got {drag_tau_us}")
    g = m_s2_to_um_per_us2(float(gravity_m_s2))
    state = np.concatenate([p, v], axis=-1)
    out = _land(state, float(substrate_z_um), g, drag_tau_us)
    t = out[..., 2]
    bad = ~(np.isfinite(t) & (t >= 0))  # NaN or ∞: rising with nothing to bring it back
    if np.any(bad):
        i = tuple(int(k) for k in np.argwhere(bad)[0])
        where = f"droplet {i[0] if len(i) == 1 else i} " if i else ""
        raise LandingError(f"{where}cannot land on z = {substrate_z_um:g} µm: at z = "
                           f"{p[i][2]:g} µm moving at vz = {um_per_us_to_m_s(v[i][2]):g} m/s")
    cov = None
    if covariance is not None:
        cov = _propagate(state, np.asarray(covariance, dtype=float), float(substrate_z_um), g,
                         drag_tau_us)
    return Landing(out[..., 0], out[..., 1], out[..., 2], um_per_us_to_m_s(out[..., 3:6]), cov)


def land_one(position_um, velocity_m_s, substrate_z_um: float, *,
             drag_tau_us: float | None = None,
             gravity_m_s2: float = STANDARD_GRAVITY_M_S2) -> tuple[float, float, float] | None:
    """:func:`predict_landing` of one droplet in scalar arithmetic, for the loop's every cycle
    (a few µs, where the array version costs ~50): (x µm, y µm, flight µs), or None when the
    droplet cannot land."""
    x, y, z = map(float, position_um)
    vx, vy, vz = (float(m_s_to_um_per_us(float(c))) for c in velocity_m_s)
    g = float(m_s2_to_um_per_us2(float(gravity_m_s2)))
    h = z - substrate_z_um
    disc = vz * vz + 2.0 * g * h
    if h < 0 or disc < 0 or (g == 0 and vz >= 0):
        return None
    t = 2.0 * h / (math.sqrt(disc) - vz) if h > 0 else 0.0
    if drag_tau_us is None:
        return x + vx * t, y + vy * t, t
    v_term = -g * drag_tau_us
    for _ in range(NEWTON_ITERATIONS):
        e = math.exp(-t / drag_tau_us)
        step = ((h + v_term * t + (vz - v_term) * drag_tau_us * (1.0 - e))
                / (v_term + (vz - v_term) * e))
        t -= step
        if abs(step) <= 1e-9 * max(abs(t), 1.0):
            break
    if not (math.isfinite(t) and t >= 0):
        return None
    reach = drag_tau_us * (1.0 - math.exp(-t / drag_tau_us))
    return x + vx * reach, y + vy * reach, t


def _propagate(state, covariance_si, substrate_z_um, g_um_us2, tau_us):
    """The landing point's 2×2 covariance (µm²) from the state's 6×6 one in (µm, m/s)."""
    # the state is in µm/µs, numerically m/s: the covariance's velocity block needs no scaling
    scale = np.array([1.0, 1.0, 1.0] + [float(m_s_to_um_per_us(1.0))] * 3)
    cov = covariance_si * scale[:, None] * scale[None, :]
    steps = np.array([1e-3, 1e-3, 1e-3, 1e-6, 1e-6, 1e-6])  # µm and µm/µs: well inside linear
    J = np.empty(state.shape[:-1] + (2, 6))
    for k in range(6):
        dk = np.zeros(6)
        dk[k] = steps[k]
        hi = _land(state + dk, substrate_z_um, g_um_us2, tau_us)
        lo = _land(state - dk, substrate_z_um, g_um_us2, tau_us)
        J[..., :, k] = (hi[..., :2] - lo[..., :2]) / (2.0 * steps[k])
    return J @ cov @ np.swapaxes(J, -1, -2)


def trajectory_angles_deg(velocity: Velocity) -> tuple[float, float, float]:
    """The trajectory's angle from the vertical (−z): projected on the XZ and YZ planes, and the
    true 3-D angle (IEC 62899-302-3's projected and true jetting angles)."""
    down = -velocity.vz_m_s
    return (math.degrees(math.atan2(velocity.vx_m_s, down)),
            math.degrees(math.atan2(velocity.vy_m_s, down)),
            math.degrees(math.atan2(math.hypot(velocity.vx_m_s, velocity.vy_m_s), down)))


def measurement_covariance(position_sigma_um: float, dt_us: float) -> np.ndarray:
    """The 6×6 covariance of (position µm, velocity m/s) of the first droplet and the velocity
    from two positions ``dt_us`` apart, each with independent σ per axis: var v = 2σ²/Δt², and
    cov(p₁, v) = −σ²/Δt (µm/µs is numerically m/s)."""
    s2 = position_sigma_um ** 2
    eye = np.eye(3)
    return np.block([[s2 * eye, -s2 / dt_us * eye],
                     [-s2 / dt_us * eye, 2 * s2 / dt_us ** 2 * eye]])
