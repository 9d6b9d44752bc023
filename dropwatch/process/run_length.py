"""How often the control charts false-alarm: the in-control average run length (ARL: subgroups
until the first signal) and the rate of alarm events of each chart as ``control_charts`` sets it
up, computed with the process parameters known (σ = s̄/c4 and the centre exact; limits estimated
from a short baseline make the realised ARL vary from run to run). Pure: numpy and scipy.

``python -m dropwatch.process.run_length [CONFIG]`` prints the figures for a config's process
section (default: the defaults), for both chart types; the README quotes them.

- X-bar/S (Shewhart, 3σ): a subgroup signals when its mean or its standard deviation is out.
  For normal values the two are independent, so p = 1 − P(X-bar in)·P(S in), with X-bar normal,
  (n − 1)S²/σ² chi-square with n − 1 degrees of freedom and the limits B3·s̄, B4·s̄ of
  ``XbarSLimits`` (s̄ = c4·σ); the subgroups are independent, so ARL = 1/p.
- EWMA: the Markov chain of Brook & Evans (Biometrika 1972) as Lucas & Saccucci
  (Technometrics 1990) use it: the in-control band cut into cells, the statistic one cell at a
  time. The cells are doubled until the ARL settles (error ∝ 1/cells²). ``Ewma`` uses the exact
  limits, narrower for the first subgroups; ``exact_limits`` follows them subgroup by subgroup
  (what a fresh chart does), or takes the asymptotic ones throughout (the tables' value).
- Alarm events: ``Chart`` raises one per excursion and re-arms after r = REARM_SUBGROUPS
  subgroups in a row inside, so an event is a signal with none in the r subgroups before it
  (or since the chart's start). In the steady state its rate is P(r in a row inside) −
  P(r + 1 in a row inside): for X-bar/S p·(1 − p)^r; for the EWMA, whose successive signals are
  correlated (an excursion lingers), from the chain started in the statistic's stationary
  N(0, λ/(2 − λ)) and kept inside the asymptotic limits.
"""

from __future__ import annotations

import argparse
import functools
import math
from dataclasses import dataclass
from typing import Callable

import numpy as np
from scipy.special import chdtr, ndtr

from dropwatch.config import ProcessSection
from dropwatch.process.control_charts import REARM_SUBGROUPS
from dropwatch.process.nozzle_process import QUANTITIES
from dropwatch.process.statistics import XbarSLimits, c4

XBAR_WIDTH_SIGMAS = 3.0  # XbarSLimits' A3 = 3/(c4·√n): the mean's limits at 3σ/√n
FIRST_STATES = 150  # cells of the EWMA's band to start from; doubled until the ARL settles
MAX_STATES = 3200
SETTLED = 1e-6  # exact EWMA limits within this fraction of the asymptotic ones count as them
SHIFT_SIGMAS = 2.0  # the mean shift, in σ of the subgroup mean, the command's last column takes


# -- X-bar/S --------------------------------------------------------------------------------------

def xbar_s_signal_probability(n: int, shift_sigmas: float = 0.0) -> float:
    """P(a subgroup of ``n`` signals on the X-bar or the S chart), the mean shifted by
    ``shift_sigmas`` σ of the subgroup mean."""
    limits = XbarSLimits(n, 0.0, c4(n))  # s̄ = c4·σ: σ = 1 known
    s_lo, s_hi = limits.s_limits()
    mean_in = ndtr(XBAR_WIDTH_SIGMAS - shift_sigmas) - ndtr(-XBAR_WIDTH_SIGMAS - shift_sigmas)
    s_in = chdtr(n - 1, (n - 1) * s_hi ** 2) - chdtr(n - 1, (n - 1) * s_lo ** 2)  # chi-square
    return float(1.0 - mean_in * s_in)


def xbar_s_arl(n: int, shift_sigmas: float = 0.0) -> float:
    """Subgroups of ``n`` until the X-bar/S chart first signals, on average."""
    return 1.0 / xbar_s_signal_probability(n, shift_sigmas)


# -- EWMA -----------------------------------------------------------------------------------------

def _edges(half_width: float, states: int) -> np.ndarray:
    return np.linspace(-half_width, half_width, states + 1)


def _step(lam: float, z: np.ndarray, edges: np.ndarray, shift_sigmas: float) -> np.ndarray:
    """P(the next statistic is in each cell between ``edges`` | it is now at each ``z``), in σ of
    the subgroup mean: z' = (1 − λ)·z + λ·x with x ~ N(shift, 1)."""
    mean = (1.0 - lam) * z[:, None] + lam * shift_sigmas
    return np.diff(ndtr((edges[None, :] - mean) / lam), axis=1)


def _half_width(lam: float, width: float, t: float = math.inf) -> float:
    """The limit at subgroup t (``Ewma.half_width``), in σ of the subgroup mean."""
    return width * math.sqrt(lam / (2.0 - lam) * (1.0 - (1.0 - lam) ** (2 * t)))


def _settled(compute: Callable[[int], np.ndarray], rtol: float) -> np.ndarray:
    """``compute(states)`` with the states doubled until the finer of two values is within
    ``rtol`` (its error, ∝ 1/states², is a third of their difference), then extrapolated to
    infinitely many states (Richardson)."""
    states, coarse = FIRST_STATES, compute(FIRST_STATES)
    while True:
        states *= 2
        fine = compute(states)
        if np.all(np.abs(fine - coarse) / 3.0 <= rtol * np.abs(fine)):
            return fine + (fine - coarse) / 3.0
        if states >= MAX_STATES:
            raise ArithmeticError(f"the Markov chain did not settle to {rtol:g} by {states} "
                                  "states")
        coarse = fine


def _ewma_arl_states(lam: float, width: float, shift_sigmas: float, exact_limits: bool,
                     states: int) -> np.ndarray:
    """The ARL with the asymptotic limits, and with the exact ones after it if
    ``exact_limits``, on ``states`` cells."""
    edges = _edges(_half_width(lam, width), states)
    centres = (edges[:-1] + edges[1:]) / 2.0
    # expected subgroups to the signal from each cell, the signalling one included
    to_signal = np.linalg.solve(np.eye(states) - _step(lam, centres, edges, shift_sigmas),
                                np.ones(states))
    start = np.zeros(1)  # z_0 = the target
    table = 1.0 + float(_step(lam, start, edges, shift_sigmas)[0] @ to_signal)
    if not exact_limits:
        return np.array([table])
    # P(N > t) summed while the exact limits still narrow the band, then as the table's
    steps = 1 if lam == 1.0 else math.ceil(math.log(SETTLED) / math.log(1.0 - lam) / 2.0)
    survive, z, mass = 1.0, start, np.ones(1)
    for t in range(1, steps):
        t_edges = _edges(_half_width(lam, width, t), states)
        mass = mass @ _step(lam, z, t_edges, shift_sigmas)
        survive += mass.sum()
        z = (t_edges[:-1] + t_edges[1:]) / 2.0
    mass = mass @ _step(lam, z, edges, shift_sigmas)
    return np.array([table, survive + mass @ to_signal])


def _ewma_arls(lam: float, width: float, shift_sigmas: float = 0.0,
               rtol: float = 1e-3) -> tuple[float, float]:
    """(ARL with the exact limits, ARL with the asymptotic ones) of ``ewma_arl``, at once."""
    table, exact = _settled(lambda states: _ewma_arl_states(lam, width, shift_sigmas, True,
                                                            states), rtol)
    return float(exact), float(table)


def ewma_arl(lam: float, width: float, shift_sigmas: float = 0.0, exact_limits: bool = True,
             rtol: float = 1e-3) -> float:
    """Subgroups until an EWMA chart (weight ``lam``, limits ± ``width`` σ of the statistic)
    started at its target first signals, on average, the mean shifted by ``shift_sigmas`` σ of
    the subgroup mean from the start. ``exact_limits``: the narrower limits of the first
    subgroups, as ``Ewma`` has them; False: the asymptotic limits throughout (the tables)."""
    if exact_limits:
        return _ewma_arls(lam, width, shift_sigmas, rtol)[0]
    return float(_settled(lambda states: _ewma_arl_states(lam, width, shift_sigmas, False,
                                                          states), rtol)[0])


def _ewma_inside_runs(lam: float, width: float, runs: int, states: int) -> np.ndarray:
    """P(k subgroups in a row inside the asymptotic limits) for k = 1 … ``runs``, in control in
    the steady state: the statistic starts in its stationary N(0, λ/(2 − λ))."""
    edges = _edges(_half_width(lam, width), states)
    centres = (edges[:-1] + edges[1:]) / 2.0
    inside = _step(lam, centres, edges, 0.0)
    mass = np.diff(ndtr(edges / math.sqrt(lam / (2.0 - lam))))
    probabilities = [mass.sum()]
    for _ in range(runs - 1):
        mass = mass @ inside
        probabilities.append(mass.sum())
    return np.array(probabilities)


def ewma_events_per_subgroup(lam: float, width: float, rtol: float = 1e-3) -> float:
    """In-control alarm events per subgroup of an EWMA ``Chart`` in the steady state."""
    r = REARM_SUBGROUPS

    def rate(states: int) -> np.ndarray:
        runs = _ewma_inside_runs(lam, width, r + 1, states)
        return runs[r - 1:r] - runs[r:r + 1]

    return float(_settled(rate, rtol)[0])


def xbar_s_events_per_subgroup(n: int) -> float:
    """In-control alarm events per subgroup of an X-bar/S ``Chart`` in the steady state."""
    p = xbar_s_signal_probability(n)
    return p * (1.0 - p) ** REARM_SUBGROUPS


# -- per chart and per nozzle ---------------------------------------------------------------------

@dataclass(frozen=True)
class ChartRates:
    """One chart's in-control figures, as a config sets it up."""

    chart: str  # "ewma" or "xbar_s"
    settings: str  # what the figures depend on, for people
    arl_subgroups: float  # to the first signal from the chart's start (EWMA: exact limits)
    table_arl_subgroups: float  # the same with the asymptotic limits throughout (the tables)
    signals_per_1000: float  # subgroups outside the limits per 1000, steady state
    events_per_1000: float  # alarm events per 1000 subgroups, steady state
    shift_arl_subgroups: float  # table ARL after a SHIFT_SIGMAS shift of the mean from the start
    charts_per_nozzle: int = len(QUANTITIES)

    @property
    def nozzle_events_per_1000(self) -> float:
        """Alarm events per 1000 subgroups of a nozzle: the sum over its charts, whether or not
        their quantities are correlated."""
        return self.charts_per_nozzle * self.events_per_1000

    @property
    def subgroups_per_event(self) -> float:
        return 1000.0 / self.events_per_1000


@functools.cache  # a second or so for an EWMA: the README's test and the command share it
def chart_rates(section: ProcessSection, chart: str | None = None) -> ChartRates:
    """The figures of ``chart`` (default: the section's) with the section's settings: the
    EWMA's ``ewma_lambda`` and ``ewma_width``, the X-bar/S subgroup size ``subgroup_cycles``."""
    chart = chart or section.chart
    if chart == "ewma":
        lam, width = section.ewma_lambda, section.ewma_width
        # the steady state's signal probability is exact: the statistic is N(0, λ/(2 − λ))
        return ChartRates(chart, f"λ {lam:g}, L {width:g} σ", *_ewma_arls(lam, width),
                          float(2000.0 * ndtr(-width)),
                          1000.0 * ewma_events_per_subgroup(lam, width),
                          ewma_arl(lam, width, SHIFT_SIGMAS, exact_limits=False))
    if chart == "xbar_s":
        n = section.subgroup_cycles
        arl = xbar_s_arl(n)
        return ChartRates(chart, f"n {n}, 3σ", arl, arl, 1000.0 * xbar_s_signal_probability(n),
                          1000.0 * xbar_s_events_per_subgroup(n), xbar_s_arl(n, SHIFT_SIGMAS))
    raise ValueError(f"chart must be ewma or xbar_s, got {chart!r}")


def report(section: ProcessSection) -> str:
    """The figures of both chart types with ``section``'s settings, as a table."""
    shift = f"ARL {SHIFT_SIGMAS:g}σ"
    lines = [
        "The control charts in control, the process's σ known:",
        "  ARL        subgroups to the first signal from the chart's start (EWMA: exact limits)",
        "  table ARL  the same with the asymptotic limits throughout (the published tables)",
        "  signals    subgroups outside the limits per 1000, steady state, per chart",
        "  events     alarm events per 1000 subgroups, steady state, per chart (re-armed after "
        f"{REARM_SUBGROUPS} inside)",
        "  per event  subgroups per alarm event, per chart",
        f"  nozzle     alarm events per 1000 subgroups of a nozzle's {len(QUANTITIES)} charts",
        f"  {shift:10} table ARL after a shift of the subgroup mean by {SHIFT_SIGMAS:g} of its σ",
        "",
        f"{'chart':7} {'settings':13} {'ARL':>8} {'table ARL':>9} {'signals':>8} {'events':>8} "
        f"{'per event':>9} {'nozzle':>8} {shift:>7}"]
    for chart in ("ewma", "xbar_s"):
        r = chart_rates(section, chart)
        mark = "  (the section's chart)" if chart == section.chart else ""
        lines.append(f"{chart:7} {r.settings:13} {r.arl_subgroups:8.1f} "
                     f"{r.table_arl_subgroups:9.1f} {r.signals_per_1000:8.4f} "
                     f"{r.events_per_1000:8.4f} {r.subgroups_per_event:9.0f} "
                     f"{r.nozzle_events_per_1000:8.4f} {r.shift_arl_subgroups:7.2f}{mark}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m dropwatch.process.run_length",
        description="The control charts' in-control run lengths and false-alarm rates.")
    parser.add_argument("config", nargs="?", help="rig config YAML whose process section to "
                        "take (default: the process section's defaults)")
    args = parser.parse_args(argv)
    section = ProcessSection()
    if args.config:
        from dropwatch.config import load_yaml

        section = ProcessSection.model_validate(load_yaml(args.config)[0].get("process") or {})
    print(report(section))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
