"""Each nozzle's verdict from its survey measures: ok, dead, weak or misdirected. Pure.

- **dead**: its droplet found in fewer than ``min_jetting_fraction`` of the cycles that could
  tell (a lost frame or an ambiguous droplet tells nothing);
- **misdirected**: jetting, its trajectory further than ``max_angle_deg`` from the head's median
  direction (the medians of the projected angles on XZ and YZ over the jetting nozzles);
- **weak**: jetting, its speed or volume below the band: ``min_speed_fraction`` /
  ``min_volume_fraction`` of the head's median over its jetting nozzles, or the absolute
  ``min_speed_m_s`` / ``min_volume_pl`` when given;
- **unknown**: no cycle could tell whether it jets.

Medians, not means, so that the bad nozzles do not move the limits they are judged by. A nozzle
that is several things at once takes the first of dead, misdirected, weak; ``reasons`` lists all.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np

from dropwatch.config import SurveySection


class NozzleState(str, enum.Enum):
    OK = "ok"
    DEAD = "dead"
    WEAK = "weak"
    MISDIRECTED = "misdirected"
    UNKNOWN = "unknown"


BAD = (NozzleState.DEAD, NozzleState.WEAK, NozzleState.MISDIRECTED)


@dataclass(frozen=True)
class Verdict:
    nozzle: str
    state: NozzleState
    reasons: tuple[str, ...]
    angle_from_median_deg: float


@dataclass(frozen=True)
class HeadHealth:
    """The verdicts in the measures' order, and the limits they were judged by."""

    verdicts: tuple[Verdict, ...]
    median_speed_m_s: float
    min_speed_m_s: float
    median_volume_pl: float
    min_volume_pl: float
    median_angle_x_deg: float
    median_angle_y_deg: float
    max_angle_deg: float

    def state(self, nozzle: str) -> NozzleState:
        return next(v.state for v in self.verdicts if v.nozzle == nozzle)

    def bad(self) -> tuple[Verdict, ...]:
        return tuple(v for v in self.verdicts if v.state in BAD)

    def counts(self) -> dict[str, int]:
        return {s.value: sum(v.state is s for v in self.verdicts) for s in NozzleState}


def _median(values) -> float:
    vals = [float(v) for v in values if math.isfinite(float(v))]
    return float(np.median(vals)) if vals else math.nan


def judge_head(measures, section: SurveySection) -> HeadHealth:
    """The :class:`HeadHealth` of ``measures`` (:class:`.nozzle_measures.NozzleMeasure`, one per
    nozzle) by the limits of ``section``."""
    jetting = [m for m in measures if math.isfinite(m.jetting_fraction)
               and m.jetting_fraction >= section.min_jetting_fraction]
    med_speed = _median(m.speed_m_s for m in jetting)
    med_volume = _median(m.volume_pl for m in jetting)
    mx = _median(m.angle_x_deg for m in jetting)
    my = _median(m.angle_y_deg for m in jetting)
    min_speed = (section.min_speed_m_s if section.min_speed_m_s is not None
                 else section.min_speed_fraction * med_speed)
    min_volume = (section.min_volume_pl if section.min_volume_pl is not None
                  else section.min_volume_fraction * med_volume)
    verdicts = []
    for m in measures:
        off = math.hypot(m.angle_x_deg - mx, m.angle_y_deg - my)
        reasons = []
        if not math.isfinite(m.jetting_fraction):
            verdicts.append(Verdict(m.nozzle, NozzleState.UNKNOWN, (
                f"no cycle of {m.cycles} could tell whether it jets (frames lost or "
                "droplets ambiguous)",), off))
            continue
        if m.jetting_fraction < section.min_jetting_fraction:
            reasons.append(f"jetted in {m.jetted} of {m.jetted + m.missed} cycles "
                           f"({m.jetting_fraction:.0%} < {section.min_jetting_fraction:.0%})")
        if math.isfinite(off) and off > section.max_angle_deg:
            reasons.append(f"trajectory {off:.3g}° from the head's median direction "
                           f"(> {section.max_angle_deg:g}°)")
        if m.speed_m_s < min_speed:  # NaN compares false: unmeasured is not weak
            reasons.append(f"speed {m.speed_m_s:.4g} m/s below {min_speed:.4g} m/s")
        if m.volume_pl < min_volume:
            reasons.append(f"volume {m.volume_pl:.4g} pL below {min_volume:.4g} pL")
        if reasons and reasons[0].startswith("jetted"):
            state = NozzleState.DEAD
        elif any(r.startswith("trajectory") for r in reasons):
            state = NozzleState.MISDIRECTED
        elif reasons:
            state = NozzleState.WEAK
        else:
            state = NozzleState.OK
        verdicts.append(Verdict(m.nozzle, state, tuple(reasons), off))
    return HeadHealth(tuple(verdicts), med_speed, min_speed, med_volume, min_volume, mx, my,
                      section.max_angle_deg)
