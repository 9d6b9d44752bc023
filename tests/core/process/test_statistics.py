"""Control charts and running statistics against the textbook constants (Montgomery, Appendix
Table VI), their in-control false-alarm rate, and numpy on known data; and the point of them: a
slow drift is flagged before any single droplet leaves its tolerance."""

import math

import numpy as np
import pytest

from dropwatch.process.statistics import Ewma, RunningStats, XbarSLimits, c4


@pytest.mark.parametrize("n, c4_, a3, b3, b4", [
    (2, 0.7979, 2.659, 0.000, 3.267),
    (5, 0.9400, 1.427, 0.000, 2.089),
    (6, 0.9515, 1.287, 0.030, 1.970),
    (10, 0.9727, 0.975, 0.284, 1.716),
    (25, 0.9896, 0.606, 0.565, 1.435),
])
def test_chart_constants_are_the_tables(n, c4_, a3, b3, b4):
    lim = XbarSLimits(n, 0.0, 1.0)
    assert c4(n) == pytest.approx(c4_, abs=5e-5)
    assert (lim.a3, lim.b3, lim.b4) == pytest.approx((a3, b3, b4), abs=5e-4)


def test_xbar_s_limits_from_a_baseline_and_their_false_alarm_rate():
    rng = np.random.default_rng(2)
    baseline = rng.normal(5.0, 0.2, (200, 5))
    lim = XbarSLimits.from_subgroups(baseline)
    assert lim.centre == pytest.approx(5.0, abs=0.01)
    assert lim.s_bar == pytest.approx(0.2 * c4(5), rel=0.03)  # E[s] = c4·σ
    lo, hi = lim.xbar_limits()
    assert hi - 5.0 == pytest.approx(3 * 0.2 / math.sqrt(5), rel=0.03)
    alarms = sum(lim.out_of_control(g)[0] for g in rng.normal(5.0, 0.2, (20_000, 5)))
    assert 25 <= alarms <= 90  # 3-sigma: 0.27 % of 20,000 = 54 expected
    assert lim.out_of_control(np.full(5, 5.0) + [0.5, 0.5, 0.5, 0.5, 0.6])[0]  # a shift of 2.5 σ
    with pytest.raises(ValueError, match="subgroup of 5"):
        lim.out_of_control([1.0, 2.0])


def test_ewma_follows_its_recursion_and_limits():
    ch = Ewma(target=10.0, sigma=1.0, lam=0.1, width=2.7)
    assert not ch.update(9.45)
    assert ch.z == pytest.approx(9.945)  # Montgomery's Example 9.2, first sample
    assert ch.half_width() == pytest.approx(0.27, abs=1e-12)  # UCL 10.27 at i = 1
    for x in [7.99, 9.29, 11.66, 12.16]:
        ch.update(x)
    assert ch.z == pytest.approx(10.0 * 0.9 ** 5 + sum(0.1 * 0.9 ** (4 - k) * x for k, x in
                                 enumerate([9.45, 7.99, 9.29, 11.66, 12.16])))
    for _ in range(500):
        ch.update(10.0)
    assert ch.half_width() == pytest.approx(2.7 * math.sqrt(0.1 / 1.9))  # steady: 10 ± 0.62


def test_a_slow_drift_is_flagged_before_any_droplet_is_out_of_tolerance():
    """Landing errors with σ 1 µm drifting by 5 µm per 1000 droplets, tolerance ±4 µm: the
    EWMA of the errors signals well before the first droplet leaves the tolerance."""
    leads = []
    for seed in range(10):
        rng = np.random.default_rng(seed)
        errors = rng.normal(0.0, 1.0, 3000) + 0.005 * np.arange(3000)
        ch = Ewma(target=0.0, sigma=1.0)
        signal = next(i for i, e in enumerate(errors) if ch.update(e))
        first_out = int(np.argmax(np.abs(errors) > 4.0))
        leads.append(first_out - signal)
    assert min(leads) > 0 and np.median(leads) > 100


def test_running_stats_match_numpy():
    rng = np.random.default_rng(3)
    x = rng.normal(2.0, 0.5, 1000) + 0.001 * np.arange(1000)
    rs = RunningStats()
    for v in x:
        rs.update(v)
    assert rs.n == 1000
    assert rs.mean == pytest.approx(x.mean(), rel=1e-12)
    assert rs.std == pytest.approx(x.std(ddof=1), rel=1e-10)
    assert rs.trend_per_sample == pytest.approx(np.polyfit(np.arange(1000), x, 1)[0], rel=1e-9)
    one = RunningStats()
    one.update(1.0)
    assert math.isnan(one.std) and math.isnan(one.trend_per_sample)
