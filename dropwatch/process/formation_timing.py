"""Drop formation over strobe delays: whether each satellite merges with the main droplet before
landing (from two delays), and when the ligament breaks off (from a series of delays).

Merge: between two delays each satellite's gap behind the main droplet (along the trajectory)
changes at the rate the two close in; a closing gap shuts when the centres are one sum of radii
apart (the droplets touch), after ``gap / rate``. The main droplet lands after the flight
:func:`dropwatch.process.landing.land_one` gives from its second position and its velocity
(the two-delay velocity, :func:`dropwatch.geometry.stereo.velocity_m_s`); the satellite merges
before landing when its gap shuts first. Satellites are matched between the delays by the rank
of their distance behind (nearest first): satellites do not overtake one another.

Break-off: the first delay at which the droplet is no longer attached to the nozzle, placed
midway between the last attached and the first detached delay, ± half their interval.

Pure functions; bad input (one delay twice, delays out of order) raises ValueError.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from dropwatch.geometry.stereo import velocity_m_s
from dropwatch.process.landing import land_one
from dropwatch.units import m_s_to_um_per_us


@dataclass(frozen=True)
class Merge:
    """One satellite's fate: its gap behind the main droplet at the second delay (µm, centre to
    centre), the rate it closes (µm/µs, > 0 closing, < 0 falling behind), the time from the
    second delay until the two touch (µs; inf when it never closes), the main droplet's flight
    from there to the substrate (µs) and whether it merges before landing."""

    gap_um: float
    closing_um_per_us: float
    time_to_merge_us: float
    flight_us: float
    merges_before_landing: bool


def predict_merges(first, second, first_delay_us: float, second_delay_us: float,
                   main_first_um, main_second_um, substrate_z_um: float, *,
                   main_diameter_um: float = 0.0) -> tuple[Merge, ...]:
    """The merges of the satellites of two :class:`~.formation.Formation` of one nozzle's
    droplets, at ``first_delay_us`` < ``second_delay_us``, the main droplet at
    ``main_first_um`` and ``main_second_um`` (stage µm), the substrate at z =
    ``substrate_z_um``. Only the satellites seen at both delays are predicted (as many as the
    fewer); ``main_diameter_um`` with each satellite's own diameter sets the touching
    distance (0: the centres must meet)."""
    dt = float(second_delay_us) - float(first_delay_us)
    if not dt > 0:
        raise ValueError(f"merge: the second delay {second_delay_us} µs must come after the "
                         f"first {first_delay_us} µs")
    v = velocity_m_s(np.asarray(main_first_um, float), np.asarray(main_second_um, float),
                     first_delay_us, second_delay_us)
    landed = land_one(main_second_um, v, substrate_z_um)
    flight_us = landed[2] if landed is not None else math.inf
    a = sorted(first.satellites, key=lambda s: s.distance_behind_um)
    b = sorted(second.satellites, key=lambda s: s.distance_behind_um)
    out = []
    for s1, s2 in zip(a, b):
        rate = (s1.distance_behind_um - s2.distance_behind_um) / dt
        d_sat = np.nanmean([s2.diameter_real_um, s2.diameter_mirror_um])
        touch = (main_diameter_um + (d_sat if math.isfinite(d_sat) else 0.0)) / 2.0
        room = max(s2.distance_behind_um - touch, 0.0)
        when = room / rate if rate > 0 else math.inf
        out.append(Merge(s2.distance_behind_um, rate, when, flight_us, when <= flight_us))
    return tuple(out)


def closing_rate_m_s(merge: Merge) -> float:
    """A merge's closing rate in m/s (the relative speed of satellite and main droplet)."""
    return merge.closing_um_per_us / float(m_s_to_um_per_us(1.0))


@dataclass(frozen=True)
class BreakOff:
    """When the ligament broke: ``break_off_us`` (NaN: not seen), ± ``uncertainty_us`` (half
    the interval it lies in); ``why`` empty when found, else why not."""

    break_off_us: float
    uncertainty_us: float
    why: str = ""


def detect_break_off(delays_us: Sequence[float], attached: Sequence[bool | None]) -> BreakOff:
    """The break-off from each delay's ``attached`` (None: not known at that delay, skipped):
    midway between the last attached delay before the first detached one and that one."""
    d = np.asarray(delays_us, dtype=float)
    if d.shape != (len(attached),):
        raise ValueError(f"break-off: {d.size} delays for {len(attached)} attachments")
    if d.size > 1 and not (np.diff(d) > 0).all():
        raise ValueError("break-off: the delays must increase")
    known = [(t, a) for t, a in zip(d, attached) if a is not None]
    last_attached = None
    for t, a in known:
        if a:
            last_attached = t
        elif last_attached is not None:
            return BreakOff((last_attached + t) / 2.0, (t - last_attached) / 2.0)
    if not known:
        return BreakOff(math.nan, math.nan, "break-off: no delay tells whether the droplet "
                                            "is attached")
    if last_attached is None:
        return BreakOff(math.nan, math.nan, f"break-off: detached already at the first delay "
                                            f"{known[0][0]:g} µs; it broke off before it")
    return BreakOff(math.nan, math.nan, f"break-off: still attached at the last delay "
                                        f"{last_attached:g} µs; it breaks off after it")
