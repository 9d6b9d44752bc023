"""The control charts' in-control run lengths and false-alarm rates: the computation against the
published tables (Montgomery Table 9.11, from Lucas & Saccucci 1990) and against seeded Monte
Carlo runs of the ``Chart`` class itself. Every tabled figure asserted here was also checked
by a Monte Carlo of 10⁵ runs or more (each within 1.2 of its standard errors)."""

import math
from types import SimpleNamespace

import numpy as np
import pytest
from scipy.special import ndtr

from dropwatch.config import ProcessSection
from dropwatch.process import run_length as rl
from dropwatch.process.control_charts import REARM_SUBGROUPS, Chart
from dropwatch.process.statistics import Ewma, XbarSLimits, c4

Z = 4.0  # standard errors a Monte Carlo may stray from the computation


def test_the_x_bar_chart_alone_at_3_sigma_runs_370_subgroups():
    # an EWMA with λ 1 is the Shewhart X-bar chart: 1/(2Φ(−3)) = 370.4
    assert rl.ewma_arl(1.0, 3.0) == pytest.approx(370.398, abs=1e-3)
    assert rl.ewma_arl(1.0, 3.0, exact_limits=False) == pytest.approx(370.398, abs=1e-3)


@pytest.mark.parametrize("lam, width, arl", [
    # Montgomery Table 9.11 (Lucas & Saccucci): the L that gives an ARL of 500 for each λ
    (0.05, 2.615, 500), (0.10, 2.814, 500), (0.20, 2.962, 500), (0.25, 2.998, 500),
    (0.40, 3.054, 500),
    (0.25, 3.0, 503),  # Lucas & Saccucci's value
    (0.10, 2.7, 369.0),  # statistics.Ewma's defaults: not the ~500 its docstring once said
    (0.20, 3.0, 559.9),
])
def test_the_ewma_arl_is_the_tables(lam, width, arl):
    # the tables' L has three decimals: 0.1 % of the ARL
    assert rl.ewma_arl(lam, width, exact_limits=False) == pytest.approx(arl, rel=1.5e-3)


def test_the_figures_of_the_ewma_docstring():
    # statistics.Ewma, λ 0.1, L 2.7: ~356 with its exact limits (Monte Carlo: 355.6 ± 0.8), and
    # a shift of one σ found in ~10 subgroups (Monte Carlo: 9.724 ± 0.010)
    assert rl.ewma_arl(0.1, 2.7) == pytest.approx(356.1, abs=0.1)
    assert rl.ewma_arl(0.1, 2.7, 1.0, exact_limits=False) == pytest.approx(9.73, abs=0.01)


def test_the_x_bar_s_chart_signals_on_either_chart_so_it_does_not_run_370():
    n = 10  # the default subgroup_cycles
    s_lo, s_hi = XbarSLimits(n, 0.0, c4(n)).s_limits()
    assert s_lo > 0.0  # n ≥ 6: the S chart has a lower limit too
    p_mean = 2 * ndtr(-3.0)
    p = rl.xbar_s_signal_probability(n)
    assert p_mean < p < 2.2 * p_mean
    assert rl.xbar_s_arl(n) == pytest.approx(175.71, abs=0.01)  # not 370
    # the limits XbarSLimits draws, on 300,000 in-control subgroups
    rng = np.random.default_rng(1)
    x = rng.standard_normal((300_000, n))
    limits = XbarSLimits(n, 0.0, c4(n))  # σ 1 known: s̄ = c4
    lo, hi = limits.xbar_limits()
    m, s = x.mean(axis=1), x.std(axis=1, ddof=1)
    p_mc = np.mean((m < lo) | (m > hi) | (s < s_lo) | (s > s_hi))
    assert abs(p_mc - p) < Z * math.sqrt(p * (1 - p) / len(x))


def test_the_x_bar_s_chart_class_signals_as_computed():
    n, subgroups = 10, 12_000
    rng = np.random.default_rng(2)
    chart = Chart("x", "µm", xbar_s=XbarSLimits(n, 0.0, c4(n)))
    signals = sum(chart.update(g)[0] for g in rng.standard_normal((subgroups, n)))
    p = rl.xbar_s_signal_probability(n)
    assert abs(signals / subgroups - p) < Z * math.sqrt(p * (1 - p) / subgroups)
    # more often than the X-bar chart alone would: its 1/370 is out by more than Z of its errors
    p_mean = 2 * ndtr(-3.0)
    assert signals / subgroups - p_mean > Z * math.sqrt(p_mean * (1 - p_mean) / subgroups)


def run_lengths(lam, width, n, runs, rng):
    """Subgroups until each of ``runs`` fresh EWMA charts first signals, in control."""
    block = iter(rng.standard_normal((int(runs * 40), n)))
    lengths = []
    for _ in range(runs):
        chart = Chart("x", "µm", ewma=Ewma(0.0, 1 / math.sqrt(n), lam, width))
        t = 1
        while not chart.update(next(block))[0]:
            t += 1
        lengths.append(t)
    return np.array(lengths)


def test_an_ewma_chart_from_its_start_runs_as_computed_with_its_exact_limits():
    # Narrow limits for short runs; the start's narrower limits then matter a lot: the
    # computation must follow them, as Ewma does, not the asymptotic limits of the tables.
    lam, width = 0.1, 1.5
    lengths = run_lengths(lam, width, 4, 1500, np.random.default_rng(3))
    mean, se = lengths.mean(), lengths.std(ddof=1) / math.sqrt(len(lengths))
    assert abs(mean - rl.ewma_arl(lam, width)) < Z * se
    assert abs(mean - rl.ewma_arl(lam, width, exact_limits=False)) > 2 * Z * se


def event_counts(chart, subgroups, n, batch, rng):
    """Alarm events of ``chart`` in each batch of ``batch`` in-control subgroups."""
    new = [chart.update(g)[1] for g in rng.standard_normal((subgroups, n))]
    return np.add.reduceat(np.array(new, dtype=float), np.arange(0, subgroups, batch))


def batch_mean(counts, batch):
    """Events per subgroup and its standard error (batch means: successive events correlate)."""
    return counts.mean() / batch, counts.std(ddof=1) / math.sqrt(len(counts)) / batch


def test_ewma_alarm_events_are_as_computed_for_correlated_signals():
    lam, width, n, subgroups, batch = 0.2, 2.0, 4, 40_000, 1000
    chart = Chart("x", "µm", ewma=Ewma(0.0, 1 / math.sqrt(n), lam, width))
    rate, se = batch_mean(event_counts(chart, subgroups, n, batch, np.random.default_rng(4)),
                          batch)
    computed = rl.ewma_events_per_subgroup(lam, width)
    assert abs(rate - computed) < Z * se
    # independent signals would give p·(1 − p)^r: far more events than an excursion makes
    p = 2 * ndtr(-width)
    assert computed < 0.7 * p * (1 - p) ** REARM_SUBGROUPS


def test_the_rearm_chain_of_independent_signals():
    # λ 1: the subgroups are independent, and an event is a signal after r subgroups inside
    width, subgroups, batch = 1.0, 20_000, 500
    p = 2 * ndtr(-width)
    assert rl.ewma_events_per_subgroup(1.0, width) == pytest.approx(
        p * (1 - p) ** REARM_SUBGROUPS, rel=1e-9)
    chart = Chart("x", "µm", ewma=Ewma(0.0, 1.0, 1.0, width))
    rate, se = batch_mean(event_counts(chart, subgroups, 1, batch, np.random.default_rng(5)),
                          batch)
    assert abs(rate - p * (1 - p) ** REARM_SUBGROUPS) < Z * se
    assert rl.xbar_s_events_per_subgroup(10) == pytest.approx(
        rl.xbar_s_signal_probability(10) * (1 - rl.xbar_s_signal_probability(10)) ** 5)


def test_the_chart_takes_sigma_from_the_baseline_as_the_computation_assumes():
    # σ = s̄/c4: the EWMA's σ of the mean s̄/(c4·√n), the X-bar/S limits from s̄ itself
    groups = [np.array([0.0, 1.0, 2.0, 4.0]), np.array([1.0, 1.0, 3.0, 3.0])]
    s_bar = np.mean([g.std(ddof=1) for g in groups])
    section = SimpleNamespace(chart="ewma", ewma_lambda=0.2, ewma_width=4.0)
    ewma = Chart.from_baseline("x", "µm", groups, 0.0, section).ewma
    assert ewma.sigma == pytest.approx(s_bar / c4(4) / 2.0)
    assert (ewma.lam, ewma.width) == (0.2, 4.0)
    section = SimpleNamespace(chart="xbar_s")
    assert Chart.from_baseline("x", "µm", groups, 0.0, section).xbar_s.s_bar == s_bar


def test_the_command_prints_both_charts_for_the_defaults(capsys):
    assert rl.main([]) == 0
    out = capsys.readouterr().out
    default = ProcessSection()
    for chart in ("ewma", "xbar_s"):
        r = rl.chart_rates(default, chart)
        assert f"{r.arl_subgroups:.1f}" in out and f"{r.events_per_1000:.4f}" in out
        assert r.nozzle_events_per_1000 == pytest.approx(5 * r.events_per_1000)  # 5 charts
    ewma = rl.chart_rates(default)
    assert ewma.chart == "ewma" and ewma.settings == "λ 0.2, L 4 σ"
    assert ewma.signals_per_1000 == pytest.approx(2000 * ndtr(-4.0))
    # ProcessSection.ewma_width: a shift of two sigmas of the mean found in under 10 subgroups
    assert ewma.shift_arl_subgroups < 10


def test_the_config_descriptions_state_the_computed_rates():
    fields = ProcessSection.model_fields
    width = fields["ewma_width"].description
    assert "per ~19,000 subgroups" in width and "(3: per ~560" in width
    assert round(1 / rl.ewma_events_per_subgroup(0.2, 4.0), -3) == 19_000
    assert round(1 / rl.ewma_events_per_subgroup(0.2, 3.0), -1) == 560
    assert "once per 370 subgroups" in fields["chart"].description
    assert round(rl.ewma_arl(1.0, 3.0)) == 370 and rl.xbar_s_arl(10) < 370
