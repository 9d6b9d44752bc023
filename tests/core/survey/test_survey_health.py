"""The head-health verdicts (dropwatch.survey.head_health) and the drive trims: planted dead,
weak and misdirected nozzles found and no other; the defaults flag nothing on realistic healthy
heads (speed σ 1 %, angle σ 0.05°, volume σ 1 %, plus the survey's own measurement noise over
20 cycles); the limits are the head's medians, which a fifth of bad nozzles does not move."""

import math

import numpy as np
import pytest

from dropwatch.config import SurveySection
from dropwatch.survey.head_health import NozzleState, judge_head
from dropwatch.survey.nozzle_measures import NozzleMeasure
from dropwatch.survey.trims import drive_trims

SPEED, VOLUME = 1.0, 100.0
# the survey's own noise on a nozzle's mean over 20 cycles: a droplet's speed σ ~0.12 %
# (0.25 µm jitter over 300 µs), its angle σ ~0.07°, its volume σ ~0.5 %
MEASURE_SPEED, MEASURE_ANGLE, MEASURE_VOLUME = 0.0012 / 20 ** 0.5, 0.07 / 20 ** 0.5, 0.005


def head(rng, n, *, dead=(), weak=(), slow_volume=(), misdirected=()):
    out = []
    for i in range(n):
        nid = f"A{i + 1}"
        speed = SPEED * (1 + 0.01 * rng.normal()) + MEASURE_SPEED * rng.normal()
        volume = VOLUME * (1 + 0.01 * rng.normal() + MEASURE_VOLUME * rng.normal())
        ax, ay = (0.3 + (0.05 + MEASURE_ANGLE) * rng.normal(),
                  -0.2 + (0.05 + MEASURE_ANGLE) * rng.normal())
        if nid in weak:
            speed *= 0.8
        if nid in slow_volume:
            volume *= 0.8
        if nid in misdirected:
            ax += 1.0
        if nid in dead:
            out.append(NozzleMeasure(nid, 1, 20, 0, 20, 0.0, 0))
            continue
        out.append(NozzleMeasure(nid, 1, 20, 20, 0, 1.0, 20, speed, 0.001, ax, ay,
                                 math.hypot(ax, ay), sized=20, volume_pl=volume))
    return out


def test_the_planted_nozzles_are_found_and_no_other():
    planted = {"A3": NozzleState.DEAD, "A10": NozzleState.WEAK, "A11": NozzleState.WEAK,
               "A40": NozzleState.MISDIRECTED}
    measures = head(np.random.default_rng(1), 64, dead=("A3",), weak=("A10",),
                    slow_volume=("A11",), misdirected=("A40",))
    health = judge_head(measures, SurveySection())
    found = {v.nozzle: v.state for v in health.bad()}
    assert found == planted
    assert health.counts()["ok"] == 60


def test_the_defaults_flag_nothing_on_realistic_healthy_heads():
    rng = np.random.default_rng(7)
    flagged = [v.nozzle for _ in range(100)
               for v in judge_head(head(rng, 128), SurveySection()).bad()]
    assert flagged == []


def test_the_limits_are_the_head_s_medians_not_moved_by_bad_nozzles():
    weak = tuple(f"A{i}" for i in range(1, 13))  # 12 of 64 slow by 20 %
    measures = head(np.random.default_rng(3), 64, weak=weak)
    health = judge_head(measures, SurveySection())
    healthy = [m.speed_m_s for m in measures if m.nozzle not in weak]
    assert health.median_speed_m_s == pytest.approx(np.median(healthy), rel=0.01)
    assert {v.nozzle for v in health.bad()} == set(weak)


def test_absolute_limits_replace_the_fractions():
    measures = head(np.random.default_rng(4), 16)
    health = judge_head(measures, SurveySection(min_speed_m_s=1.5))
    assert health.min_speed_m_s == 1.5
    assert all(v.state is NozzleState.WEAK for v in health.verdicts)


def test_a_dead_nozzle_is_dead_before_anything_else_and_unjudged_is_unknown():
    measures = head(np.random.default_rng(5), 8)
    measures[2] = NozzleMeasure("A3", 1, 20, 2, 18, 0.1, 2, 0.5, 0.0, 5.0, 0.0, 5.0)
    measures[4] = NozzleMeasure("A5", 1, 20, 0, 0, math.nan, 0)
    health = judge_head(measures, SurveySection())
    assert health.state("A3") is NozzleState.DEAD
    assert len(health.verdicts[2].reasons) == 3  # jetting, angle and speed all said
    assert health.state("A5") is NozzleState.UNKNOWN
    assert health.state("A5") not in [v.state for v in health.bad()]


def test_trims_bring_each_jetting_nozzle_to_the_median_speed():
    measures = head(np.random.default_rng(6), 16, dead=("A2",), weak=("A5",))
    health = judge_head(measures, SurveySection())
    trims = {t.nozzle: t for t in drive_trims(measures, health, 0.05)}
    assert "A2" not in trims and len(trims) == 15
    for m in measures:
        if m.nozzle in trims:
            assert m.speed_m_s + 0.05 * trims[m.nozzle].trim_V == pytest.approx(
                health.median_speed_m_s, abs=1e-12)
    assert trims["A5"].trim_V == pytest.approx(0.2 * SPEED / 0.05, rel=0.1)  # 20 % slow: ~4 V
    assert drive_trims(measures, health, math.nan) == ()
