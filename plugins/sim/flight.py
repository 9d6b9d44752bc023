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
    # Volume and shape (issue 16). The volume is droplet_volume_pl (None: the sphere of
    # droplet_diameter_um) plus volume_per_volt_pl per volt of drive above ref_voltage_V.
    droplet_volume_pl: float | None = None
    volume_per_volt_pl: float = 0.0
    # A spheroid with a vertical axis: aspect = vertical ÷ horizontal semi-axis, volume kept;
    # after break-off it oscillates about droplet_aspect and decays.
    droplet_aspect: float = 1.0
    aspect_amplitude: float = 0.0
    oscillation_period_us: float = 60.0
    oscillation_decay_us: float = 100.0
    # Before break_off_us (None or 0: never) a ligament joins the droplet to the nozzle tip.
    break_off_us: float | None = None
    ligament_diameter_um: float = 10.0
    satellite_volume_pl: float | None = None  # None: the sphere of satellite_diameter_um
    satellite_speed_ratio: float = 1.0  # a satellite's velocity ÷ the main droplet's
    # On a head (issue 17): the change of the fall speed its fired neighbours' pulses make
    # (crosstalk). The lateral speed is held, as when the drive changes.
    crosstalk_fall_m_s: float = 0.0

    def voltage_V(self, droplet_number: int | None = None) -> float:
        """The drive voltage a droplet is jetted at, the step included once it has happened."""
        stepped = (droplet_number is not None and self.drive_step_at_droplet is not None
                   and droplet_number >= self.drive_step_at_droplet)
        return self.drive_voltage_V + (self.drive_step_V if stepped else 0.0)

    def fall_speed_m_s(self, droplet_number: int | None = None) -> float:
        """Nominal downward speed at the drive voltage (linear model about the reference)."""
        return self.speed_at_ref_m_s + self.speed_per_volt_m_s * (
            self.voltage_V(droplet_number) - self.ref_voltage_V) + self.crosstalk_fall_m_s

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

    def volume_at_pl(self, droplet_number: int | None = None) -> float:
        """The head droplet's volume at the drive voltage of ``droplet_number`` (the
        uncommanded step included), pL; 0 when the drive is too low to jet any."""
        base = (sphere_volume_pl(self.droplet_diameter_um) if self.droplet_volume_pl is None
                else self.droplet_volume_pl)
        return max(0.0, base + self.volume_per_volt_pl * (self.voltage_V(droplet_number)
                                                          - self.ref_voltage_V))

    def diameter_at_um(self, droplet_number: int | None = None) -> float:
        """The equivalent sphere's diameter of :meth:`volume_at_pl`, µm: droplet_diameter_um
        itself when no volume or drive term changes it (so its frames stay bit for bit)."""
        drive_term = self.volume_per_volt_pl * (self.voltage_V(droplet_number)
                                                - self.ref_voltage_V)
        if self.droplet_volume_pl is None and drive_term == 0.0:
            return self.droplet_diameter_um
        return sphere_diameter_um(self.volume_at_pl(droplet_number))

    def satellite_diameter_at_um(self) -> float:
        return (self.satellite_diameter_um if self.satellite_volume_pl is None
                else sphere_diameter_um(self.satellite_volume_pl))

    def satellite_pl(self) -> float:
        """One satellite's volume, pL."""
        return (sphere_volume_pl(self.satellite_diameter_um) if self.satellite_volume_pl is None
                else self.satellite_volume_pl)

    @property
    def breaks_off(self) -> bool:
        return self.break_off_us is not None and self.break_off_us > 0.0

    def attached(self, t_us: float) -> bool:
        """Whether the droplet is still joined to the nozzle by its ligament at ``t_us``."""
        return self.breaks_off and t_us < self.break_off_us

    def aspect_at(self, t_us: float) -> float:
        """Vertical ÷ horizontal semi-axis at ``t_us`` after the pulse: droplet_aspect until
        break-off (from 0 when none is set), then a damped oscillation about it."""
        t_b = self.break_off_us if self.breaks_off else 0.0
        if t_us < t_b or self.aspect_amplitude == 0.0:
            return self.droplet_aspect
        tau = t_us - t_b
        return self.droplet_aspect * (1.0 + self.aspect_amplitude
                                      * math.exp(-tau / self.oscillation_decay_us)
                                      * math.cos(2.0 * math.pi * tau / self.oscillation_period_us))


UM3_PER_PL = 1000.0


def sphere_volume_pl(diameter_um: float) -> float:
    return math.pi / 6.0 * diameter_um**3 / UM3_PER_PL


def sphere_diameter_um(volume_pl: float) -> float:
    """The equivalent sphere's diameter, d = (6V/π)^(1/3)."""
    return (6.0 * volume_pl * UM3_PER_PL / math.pi) ** (1.0 / 3.0)


def spheroid_semi_axes_um(diameter_um: float, aspect: float) -> tuple[float, float]:
    """(horizontal a, vertical c) semi-axes of the spheroid with the volume of the sphere of
    ``diameter_um`` and c/a = aspect: a = r·k^(−1/3), c = r·k^(2/3) (a²c = r³)."""
    r = diameter_um / 2.0
    return r * aspect ** (-1.0 / 3.0), r * aspect ** (2.0 / 3.0)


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
    diameter_um: float  # the equivalent sphere's (merged satellites included)
    satellites_um: tuple[np.ndarray, ...]
    satellite_diameter_um: float
    aspect: float = 1.0  # vertical ÷ horizontal semi-axis of the spheroid
    satellite_volumes_pl: tuple[float, ...] = ()  # one per satellite in satellites_um
    attached: bool = False  # still joined to the nozzle by its ligament
    ligament_diameter_um: float = 0.0
    break_off_us: float | None = None
    satellite_smear_ratio: float = 1.0  # a satellite's image motion ÷ the droplet's

    @property
    def volume_pl(self) -> float:
        return sphere_volume_pl(self.diameter_um)

    def semi_axes_um(self) -> tuple[float, float]:
        """(horizontal, vertical) semi-axes, µm."""
        if self.diameter_um <= 0:
            return 0.0, 0.0
        return spheroid_semi_axes_um(self.diameter_um, self.aspect)

    def ligament_um(self, nozzle_um) -> tuple[np.ndarray, float]:
        """The droplet's top (µm, the ligament's lower end) and the ligament's length from the
        nozzle tip, µm (0 when detached or while the droplet's top is still above the tip)."""
        top = self.position_um + np.array([0.0, 0.0, self.semi_axes_um()[1]])
        if not (self.attached and self.present):
            return top, 0.0
        gap = np.asarray(nozzle_um, dtype=float) - top
        return top, float(np.linalg.norm(gap)) if gap[2] > 0 else 0.0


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
    t_mid = t0 + pulse_width_us / 2.0

    volume = model.volume_at_pl(droplet_number)
    diameter = model.diameter_at_um(droplet_number) if volume > 0 else 0.0
    attached = model.attached(t_mid)
    satellites: list[np.ndarray] = []
    satellite_volumes: list[float] = []
    # Satellites are part of the ligament until it breaks off.
    if (u_satellite < model.satellite_probability and model.satellite_count > 0
            and not attached):
        upstream = -velocity / np.linalg.norm(velocity)
        fixed_gap = model.satellite_speed_ratio == 1.0 and not model.breaks_off
        # Otherwise each satellite leaves the break-off (t = 0 when none is set) at its gap
        # behind the droplet and moves at its own velocity, ratio × the droplet's.
        t_ref = model.break_off_us if model.breaks_off else 0.0
        lag_um = (model.satellite_speed_ratio - 1.0) * position_at(
            np.zeros(3), velocity, t_mid - t_ref)
        for k in range(model.satellite_count):
            gap = model.satellite_gap_um * (k + 1)
            if fixed_gap:
                satellites.append(mid + upstream * gap)
                satellite_volumes.append(model.satellite_pl())
                continue
            where = mid + upstream * gap + lag_um
            reach = (diameter + model.satellite_diameter_at_um()) / 2.0
            caught_up = (model.satellite_speed_ratio > 1.0
                         and float((where - mid) @ upstream) <= reach)
            if caught_up:  # it reached the droplet: one droplet now
                volume += model.satellite_pl()
                diameter = sphere_diameter_um(volume)
            else:
                satellites.append(where)
                satellite_volumes.append(model.satellite_pl())
    present = not (u_missing < model.missing_probability or model.clogged(droplet_number)
                   or volume <= 0.0)
    return DropletSample(
        number=droplet_number, present=present, delay_us=t0, velocity_m_s=velocity,
        position_um=mid, start_um=start, end_um=end,
        diameter_um=diameter, satellites_um=tuple(satellites) if present else (),
        satellite_diameter_um=model.satellite_diameter_at_um(),
        aspect=model.aspect_at(t_mid),
        satellite_volumes_pl=tuple(satellite_volumes) if present else (),
        attached=attached and present, ligament_diameter_um=model.ligament_diameter_um,
        break_off_us=model.break_off_us if model.breaks_off else None,
        satellite_smear_ratio=model.satellite_speed_ratio)
