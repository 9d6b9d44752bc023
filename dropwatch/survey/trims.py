"""Per-nozzle drive trims: the change of drive voltage that would bring each jetting nozzle to
the head's median speed, from the head's speed gained per volt. Pure.

First order: ΔV = (median speed − the nozzle's speed) / slope. The slope is the head's (one
figure, measured by stepping the whole drive, or given): a nozzle's own response may differ, so
a trim is a proposal to apply and survey again, not a correction to trust blindly. Dead nozzles
and nozzles without a speed get none.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from dropwatch.survey.head_health import HeadHealth, NozzleState


@dataclass(frozen=True)
class Trim:
    nozzle: str
    speed_m_s: float
    target_speed_m_s: float
    trim_V: float


def drive_trims(measures, health: HeadHealth, speed_per_volt_m_s: float) -> tuple[Trim, ...]:
    """One :class:`Trim` per jetting nozzle with a speed (``measures`` and ``health`` in the
    same order); none at all when the slope is not a finite non-zero number."""
    slope = float(speed_per_volt_m_s)
    target = health.median_speed_m_s
    if not (math.isfinite(slope) and slope != 0 and math.isfinite(target)):
        return ()
    return tuple(Trim(m.nozzle, m.speed_m_s, target, (target - m.speed_m_s) / slope)
                 for m, v in zip(measures, health.verdicts)
                 if v.state not in (NozzleState.DEAD, NozzleState.UNKNOWN)
                 and math.isfinite(m.speed_m_s))
