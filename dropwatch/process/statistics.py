"""Process statistics for a nozzle's stream of droplets: running mean, standard deviation and
trend, and the control limits that flag a slow drift before any single droplet is out of
tolerance (Shewhart X-bar/S charts and the EWMA chart, as in Montgomery, *Introduction to
Statistical Quality Control*, §6.3 and §9.2). Pure: state in, state out, no I/O.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.special import gammaln


def c4(n: int) -> float:
    """E[s]/σ for subgroups of n normal values: √(2/(n−1))·Γ(n/2)/Γ((n−1)/2)."""
    if n < 2:
        raise ValueError(f"a subgroup needs at least 2 values, got {n}")
    return math.sqrt(2.0 / (n - 1)) * math.exp(gammaln(n / 2.0) - gammaln((n - 1) / 2.0))


@dataclass(frozen=True)
class XbarSLimits:
    """3-sigma limits of the X-bar and S charts for subgroups of ``n``, from a baseline's grand
    mean and mean standard deviation (Montgomery Eqs. 6.28–6.29: A3, B3, B4 from c4)."""

    n: int
    centre: float
    s_bar: float

    @classmethod
    def from_subgroups(cls, subgroups) -> "XbarSLimits":
        """From a baseline of k subgroups × n values (in control, by assumption)."""
        x = np.asarray(subgroups, dtype=float)
        if x.ndim != 2 or x.shape[1] < 2 or x.shape[0] < 1:
            raise ValueError(f"subgroups must be k × n with n ≥ 2, got shape {x.shape}")
        return cls(x.shape[1], float(x.mean()), float(x.std(axis=1, ddof=1).mean()))

    @property
    def a3(self) -> float:
        return 3.0 / (c4(self.n) * math.sqrt(self.n))

    @property
    def b3(self) -> float:
        c = c4(self.n)
        return max(0.0, 1.0 - 3.0 * math.sqrt(1.0 - c * c) / c)

    @property
    def b4(self) -> float:
        c = c4(self.n)
        return 1.0 + 3.0 * math.sqrt(1.0 - c * c) / c

    def xbar_limits(self) -> tuple[float, float]:
        return self.centre - self.a3 * self.s_bar, self.centre + self.a3 * self.s_bar

    def s_limits(self) -> tuple[float, float]:
        return self.b3 * self.s_bar, self.b4 * self.s_bar

    def out_of_control(self, subgroup) -> tuple[bool, bool]:
        """(X-bar outside its limits, S outside its limits) for one new subgroup of n."""
        x = np.asarray(subgroup, dtype=float)
        if x.shape != (self.n,):
            raise ValueError(f"a subgroup of {self.n} values was expected, got shape {x.shape}")
        lo, hi = self.xbar_limits()
        s_lo, s_hi = self.s_limits()
        m, s = float(x.mean()), float(x.std(ddof=1))
        return not lo <= m <= hi, not s_lo <= s <= s_hi


@dataclass
class Ewma:
    """The EWMA chart of one quantity: z_t = λ·x_t + (1 − λ)·z_{t−1} from z_0 = ``target``, with
    the exact time-varying limits target ± L·σ·√(λ/(2 − λ)·(1 − (1 − λ)^(2t))) (Montgomery Eq.
    9.24). λ = 0.1 and L = 2.7 give an in-control average run length of ~370 samples with the
    asymptotic limits (the tables' figure; ~356 with these exact ones) and find a shift of one σ
    in ~10 samples (``run_length`` computes both)."""

    target: float
    sigma: float
    lam: float = 0.1
    width: float = 2.7  # L
    z: float = field(default=math.nan)
    t: int = 0

    def __post_init__(self) -> None:
        if not 0.0 < self.lam <= 1.0:
            raise ValueError(f"lam must be in (0, 1], got {self.lam}")
        if not self.sigma > 0.0:
            raise ValueError(f"sigma must be positive, got {self.sigma}")
        if math.isnan(self.z):
            self.z = self.target

    def half_width(self) -> float:
        """The limits' half-width at the current sample (0 before the first)."""
        lam = self.lam
        return self.width * self.sigma * math.sqrt(
            lam / (2.0 - lam) * (1.0 - (1.0 - lam) ** (2 * self.t)))

    def update(self, x: float) -> bool:
        """Take sample ``x``; True when the statistic is outside its limits."""
        self.t += 1
        self.z = self.lam * float(x) + (1.0 - self.lam) * self.z
        return abs(self.z - self.target) > self.half_width()


@dataclass
class RunningStats:
    """Mean, standard deviation and linear trend per sample of a stream (Welford's update for
    the moments; the trend is the least-squares slope against the sample index)."""

    n: int = 0
    mean: float = 0.0
    _m2: float = 0.0
    _sxy: float = 0.0  # Σ (i − ī)(x − x̄), updated like Welford's co-moment

    def update(self, x: float) -> None:
        x = float(x)
        self.n += 1
        i = float(self.n - 1)  # the sample's index, 0-based
        dx = x - self.mean
        di = i - (self.n - 2) / 2.0 if self.n > 1 else 0.0  # i minus the previous mean index
        self.mean += dx / self.n
        self._m2 += dx * (x - self.mean)
        self._sxy += di * (x - self.mean)

    @property
    def std(self) -> float:
        return math.sqrt(self._m2 / (self.n - 1)) if self.n > 1 else math.nan

    @property
    def trend_per_sample(self) -> float:
        """The least-squares slope of the values against their index (units per sample)."""
        if self.n < 2:
            return math.nan
        sxx = self.n * (self.n * self.n - 1) / 12.0  # Σ (i − ī)² for i = 0 … n − 1
        return self._sxy / sxx
