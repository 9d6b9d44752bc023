"""Droplet flight: where a jetted droplet is at the strobe delay. Pure: state comes in, a sample
goes out; randomness only from the generator passed in.

World frame: stage micrometres, Z up; the droplet leaves the nozzle tip (the stage position)
falling toward −Z. Faults are all off by default.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from dropwatch.api import units


@dataclass(frozen=True)
class FlightModel:
    """Jetting physics and faults. Speeds in m/s, lengths in µm, times in µs."""

    drive_voltage_V: float = 42.0
    ref_voltage_V: float = 42.0
    speed_at_ref_m_s: float = 1.0
    speed_per_volt_m_s: float = 0.05
    # Tilt of the trajectory from vertical at the reference voltage. The lateral velocity it gives
    # is held fixed when the voltage changes: the drive pushes along −Z only (paper Fig. 12).
    tilt_x_deg: float = 0.2
    tilt_y_deg: float = -0.1
    droplet_diameter_um: float = 60.0
    position_jitter_um: float = 0.0  # σ per axis, droplet to droplet
    speed_jitter_m_s: float = 0.0  # σ of the fall speed, droplet to droplet
    delay_jitter_us: float = 0.0  # σ of the flash time about the commanded delay
    satellite_probability: float = 0.0
    satellite_count: int = 1
    satellite_diameter_um: float = 15.0
    satellite_gap_um: float = 80.0  # centre to centre along the trajectory, trailing (upstream)
    missing_probability: float = 0.0
    drift_um_per_1000: tuple[float, float, float] = (0.0, 0.0, 0.0)  # per 1000 droplets jetted
    # A step of the drive voltage the controller did not command (a failing driver, a supply
    # sag) from droplet number drive_step_at_droplet on; and a nozzle that clogs for good.
    drive_step_V: float = 0.0
    drive_step_at_droplet: int | None = None
    clog_at_droplet: int | None = None

    def voltage_V(self, droplet_number: int | None = None) -> float:
        """The drive voltage a droplet is jetted at, the step included once it has happened."""
        stepped = (droplet_number is not None and self.drive_step_at_droplet is not None
                   and droplet_number >= self.drive_step_at_droplet)
        return self.drive_voltage_V + (self.drive_step_V if stepped else 0.0)

    def fall_speed_m_s(self, droplet_number: int | None = None) -> float:
        """Nominal downward speed at the drive voltage (linear model about the reference)."""
        return self.speed_at_ref_m_s + self.speed_per_volt_m_s * (
            self.voltage_V(droplet_number) - self.ref_voltage_V)

    def clogged(self, droplet_number: int) -> bool:
        return self.clog_at_droplet is not None and droplet_number >= self.clog_at_droplet

    def velocity_m_s(self, fall_speed_m_s: float | None = None) -> np.ndarray:
        """(vx, vy, vz) in m/s; vz = −fall speed."""
        fall = self.fall_speed_m_s() if fall_speed_m_s is None else fall_speed_m_s
        vx = self.speed_at_ref_m_s * math.tan(math.radians(self.tilt_x_deg))
        vy = self.speed_at_ref_m_s * math.tan(math.radians(self.tilt_y_deg))
        return np.array([vx, vy, -fall])

    def drift_um(self, droplet_number: int) -> np.ndarray:
        return np.asarray(self.drift_um_per_1000, dtype=float) * (droplet_number / 1000.0)


@dataclass(frozen=True)
class DropletSample:
    """One droplet as the flash saw it. ``position_um`` is at mid-flash (the centroid of the
    motion-smeared image); ``start_um``/``end_um`` bound the flash."""

    number: int
    present: bool
    delay_us: float  # the actual flash start after the pulse, jitter included
    velocity_m_s: np.ndarray
    position_um: np.ndarray
    start_um: np.ndarray
    end_um: np.ndarray
    diameter_um: float
    satellites_um: tuple[np.ndarray, ...]
    satellite_diameter_um: float


def position_at(nozzle_um, velocity_m_s, t_us: float) -> np.ndarray:
    """Ballistic position t_us after leaving ``nozzle_um`` (no drag, no gravity: over < 1 ms at
    ~1 m/s both move the droplet by far less than a micrometre)."""
    v_um_per_us = units.m_s_to_um_per_us(np.asarray(velocity_m_s, dtype=float))
    return np.asarray(nozzle_um, dtype=float) + v_um_per_us * t_us


def sample_droplet(model: FlightModel, nozzle_um, delay_us: float, pulse_width_us: float,
                   droplet_number: int, rng: np.random.Generator) -> DropletSample:
    """Draw one droplet. The same number of random values is drawn whatever the fault settings,
    so switching one fault on does not reshuffle the others' draws."""
    u_missing, u_satellite = rng.random(2)
    jitter = rng.standard_normal(3) * model.position_jitter_um
    fall = (model.fall_speed_m_s(droplet_number)
            + rng.standard_normal() * model.speed_jitter_m_s)
    t0 = max(0.0, delay_us + rng.standard_normal() * model.delay_jitter_us)

    velocity = model.velocity_m_s(fall)
    offset = jitter + model.drift_um(droplet_number)
    start = position_at(nozzle_um, velocity, t0) + offset
    end = position_at(nozzle_um, velocity, t0 + pulse_width_us) + offset
    mid = (start + end) / 2.0

    satellites: tuple[np.ndarray, ...] = ()
    if u_satellite < model.satellite_probability and model.satellite_count > 0:
        upstream = -velocity / np.linalg.norm(velocity)
        satellites = tuple(mid + upstream * model.satellite_gap_um * (k + 1)
                           for k in range(model.satellite_count))
    present = not (u_missing < model.missing_probability or model.clogged(droplet_number))
    return DropletSample(
        number=droplet_number, present=present, delay_us=t0, velocity_m_s=velocity,
        position_um=mid, start_um=start, end_um=end, diameter_um=model.droplet_diameter_um,
        satellites_um=satellites if present else (),
        satellite_diameter_um=model.satellite_diameter_um)
