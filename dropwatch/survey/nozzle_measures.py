"""Each nozzle's measures over its survey cycles: jetting fraction, speed, trajectory angles,
landing offset, volume and satellites. Pure: samples in, numbers out.

A cycle is the monitor's two strobe delays, one droplet of the nozzle at each: both located, they
give the cycle's velocity (the two-delay method, :func:`dropwatch.geometry.stereo.velocity_m_s`)
and from it the trajectory angles from the vertical (as :class:`dropwatch.types.ProcessSample`
has them) and where the first droplet lands (:func:`dropwatch.process.landing.land_one`) on a
substrate ``standoff_um`` below the nozzle's tip. The tip's height is where the droplets came
from, each first droplet traced back along its velocity to the pulse (as the process and the
sweep locate it: positions are in the calibration's frame, in which a droplet at the calibration
delay is at the stage position, so the tip is not at the stage's height). The landing offset is
the landing point less the nozzle's nominal position (the head's reference and the nozzle's
offset in the layout) across the substrate.

A cycle jetted when its droplet was located in either frame; it missed when both frames found
nothing traced to the nozzle (``missing``); a lost frame or an ambiguous droplet counts neither
way.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields

import numpy as np

from dropwatch.geometry.stereo import velocity_m_s
from dropwatch.process.landing import land_one, trajectory_angles_deg
from dropwatch.types import Velocity

_NAN = math.nan
OK, MISSING = "ok", "missing"  # DropletStatus values a sample keeps; any other: unknown


@dataclass(frozen=True)
class CycleSample:
    """One nozzle's droplets in one cycle: each frame's droplet status (a
    :class:`dropwatch.types.DropletStatus` value, or ``lost`` when the frame was not grabbed),
    the located positions (stage µm; None unless ok), the cycle's mean sized volume (pL, NaN
    where not sized) and the satellites seen beside the first droplet (-1: not located)."""

    cycle: int
    first_status: str
    second_status: str
    first_um: tuple[float, float, float] | None = None
    second_um: tuple[float, float, float] | None = None
    volume_pl: float = _NAN
    satellites: int = -1

    @property
    def jetted(self) -> bool:
        return OK in (self.first_status, self.second_status)

    @property
    def missed(self) -> bool:
        return self.first_status == MISSING and self.second_status == MISSING

    def to_json(self) -> dict:
        d = asdict(self)
        d["volume_pl"] = None if not math.isfinite(self.volume_pl) else self.volume_pl
        return d

    @classmethod
    def from_json(cls, d: dict) -> "CycleSample":
        names = {f.name for f in fields(cls)}
        d = {k: v for k, v in d.items() if k in names}
        for key in ("first_um", "second_um"):
            if d.get(key) is not None:
                d[key] = tuple(float(v) for v in d[key])
        d["volume_pl"] = _NAN if d.get("volume_pl") is None else float(d["volume_pl"])
        return cls(**d)


@dataclass(frozen=True)
class NozzleMeasure:
    """A nozzle's survey figures (NaN where nothing measured them)."""

    nozzle: str
    field: int
    cycles: int
    jetted: int
    missed: int
    jetting_fraction: float
    velocities: int  # cycles with both droplets located: the speed's and angles' sample
    speed_m_s: float = _NAN
    speed_sigma_m_s: float = _NAN
    angle_x_deg: float = _NAN
    angle_y_deg: float = _NAN
    angle_deg: float = _NAN
    landing_offset_x_um: float = _NAN
    landing_offset_y_um: float = _NAN
    sized: int = 0
    volume_pl: float = _NAN
    volume_sigma_pl: float = _NAN
    satellites_per_droplet: float = _NAN


def _mean(values) -> float:
    return float(np.mean(values)) if len(values) else _NAN


def _sigma(values) -> float:
    return float(np.std(values, ddof=1)) if len(values) > 1 else _NAN


def measure_nozzle(nozzle: str, field: int, samples, nominal_um, delays_us: tuple[float, float],
                   standoff_um: float, drag_tau_us: float | None = None) -> NozzleMeasure:
    """The figures of ``nozzle`` (surveyed in field number ``field``) from its ``samples``
    (:class:`CycleSample`), the nozzle's nominal tip ``nominal_um`` (stage µm), the two strobe
    delays of a cycle and the substrate's stand-off below the tip."""
    d1, d2 = delays_us
    nominal = np.asarray(nominal_um, dtype=float)
    jetted = sum(s.jetted for s in samples)
    missed = sum(s.missed for s in samples)
    judged = jetted + missed
    speeds, ax, ay, a, lx, ly, flights = [], [], [], [], [], [], []
    for s in samples:
        if s.first_um is None or s.second_um is None:
            continue
        v = velocity_m_s(s.first_um, s.second_um, d1, d2)
        vel = Velocity(*map(float, v))
        speeds.append(vel.speed_m_s)
        angles = trajectory_angles_deg(vel)
        ax.append(angles[0])
        ay.append(angles[1])
        a.append(angles[2])
        flights.append((s.first_um, v))
    if flights:  # µm/µs is numerically m/s: the tip is the first droplet less v·d1
        substrate_z_um = float(np.mean([p[2] - v[2] * d1 for p, v in flights])) - standoff_um
    for p, v in flights:
        landed = land_one(p, v, substrate_z_um, drag_tau_us=drag_tau_us)
        if landed is not None:
            lx.append(landed[0] - nominal[0])
            ly.append(landed[1] - nominal[1])
    volumes = [s.volume_pl for s in samples if math.isfinite(s.volume_pl)]
    sats = [s.satellites for s in samples if s.satellites >= 0]
    return NozzleMeasure(
        nozzle, field, len(samples), jetted, missed,
        jetted / judged if judged else _NAN, len(speeds),
        _mean(speeds), _sigma(speeds), _mean(ax), _mean(ay), _mean(a), _mean(lx), _mean(ly),
        len(volumes), _mean(volumes), _sigma(volumes), _mean(sats))
