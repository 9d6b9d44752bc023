"""A nozzle's control charts: one per watched quantity on the subgroups, set up from a baseline
(EWMA on the subgroup means, or Shewhart X-bar/S), each alarming once per excursion. Pure."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from dropwatch.process.statistics import Ewma, XbarSLimits, c4

REARM_SUBGROUPS = 5  # in-control subgroups in a row before a chart may alarm again


@dataclass
class Chart:
    """One quantity's chart on subgroup means (EWMA) or means and sigmas (X-bar/S)."""

    name: str
    unit: str
    ewma: Ewma | None = None
    xbar_s: XbarSLimits | None = None
    signalling: bool = False
    inside: int = 0  # subgroups in a row inside the limits since the last signal

    @classmethod
    def from_baseline(cls, name: str, unit: str, groups: list[np.ndarray], centre: float,
                      section) -> "Chart":
        """From the baseline's subgroups of this quantity (the first n values of each): the
        mean within-subgroup standard deviation s̄ sets the limits about ``centre``."""
        n = min(len(g) for g in groups)
        s_bar = float(np.mean([g[:n].std(ddof=1) for g in groups]))
        s_bar = max(s_bar, 1e-12)  # a noiseless simulation still needs positive limits
        if section.chart == "ewma":
            sigma_mean = s_bar / c4(n) / math.sqrt(n)
            return cls(name, unit, ewma=Ewma(centre, sigma_mean, section.ewma_lambda,
                                             section.ewma_width))
        return cls(name, unit, xbar_s=XbarSLimits(n, centre, s_bar))

    def charted(self, values: np.ndarray) -> np.ndarray | None:
        """The values of a subgroup this chart takes: all of them for an EWMA, the first n for
        X-bar/S (its limits are for subgroups of n, as set up); None when there are too few (a
        subgroup with cycles not sized has fewer volumes)."""
        n = self.xbar_s.n if self.xbar_s is not None else 2
        if len(values) < n:
            return None
        return values[:n] if self.xbar_s is not None else values

    def update(self, values: np.ndarray) -> tuple[bool, bool]:
        """Take one subgroup's values: (outside the limits, and newly so: alarm)."""
        if self.ewma is not None:
            out = self.ewma.update(float(values.mean()))
        else:
            out = any(self.xbar_s.out_of_control(values))
        if out:
            self.inside = 0
            new, self.signalling = not self.signalling, True
            return True, new
        self.inside += 1
        # re-armed only once clearly back: a statistic hovering at its limit (a slow drift)
        # would otherwise alarm at every crossing
        if self.inside >= REARM_SUBGROUPS:
            self.signalling = False
        return False, False

    def describe(self, values: np.ndarray) -> tuple[str, dict]:
        """The alarm's text and details for the subgroup that raised it."""
        unit = self.unit
        if self.ewma is not None:
            e = self.ewma
            return (f"{self.name} drifts: EWMA {e.z:.4g} {unit} outside {e.target:.4g} ± "
                    f"{e.half_width():.3g} {unit}",
                    {"statistic": e.z, "centre": e.target, "half_width": e.half_width()})
        lo, hi = self.xbar_s.xbar_limits()
        s = float(values.std(ddof=1))
        return (f"{self.name} out of control: subgroup mean {values.mean():.4g} {unit}, X-bar "
                f"limits [{lo:.4g}, {hi:.4g}], S {s:.3g}",
                {"statistic": float(values.mean()), "limits": [lo, hi], "s": s,
                 "s_limits": list(self.xbar_s.s_limits())})
