"""The default correction policy's limits on a simulated process: it never exceeds its clamp or
its rate, follows a step without overshoot or oscillation, leaves noise inside the deadband
alone without chattering at its edge, and says when a needed correction is beyond its clamp."""

import numpy as np
import pytest

from dropwatch.process.controllers import IntegralController


def run(ctrl, disturbance, noise=0.0, seed=0):
    """A process whose measured error is its disturbance plus the correction applied so far
    (the correction takes effect before the next measurement)."""
    rng = np.random.default_rng(seed)
    errors, proposals = [], []
    for d in disturbance:
        e = np.asarray(d, dtype=float) + ctrl.offset + rng.normal(0.0, noise, ctrl.offset.shape)
        errors.append(e)
        proposals.append(ctrl.update(e))
    return np.array(errors), proposals


def test_never_exceeds_its_rate_or_its_clamp():
    rng = np.random.default_rng(1)
    ctrl = IntegralController(2, gain=1.0, max_step=3.0, max_offset=20.0)
    for _ in range(5000):
        p = ctrl.update(rng.normal(0.0, 40.0, 2))
        assert np.all(np.abs(p.step) <= 3.0 + 1e-12)
        assert np.all(np.abs(p.offset) <= 20.0 + 1e-12)


@pytest.mark.parametrize("gain", [0.2, 0.5, 1.0])
def test_a_step_is_followed_without_overshoot_or_oscillation(gain):
    ctrl = IntegralController(1, gain=gain, deadband=0.5, hysteresis=0.25, max_step=4.0)
    errors, proposals = run(ctrl, [[0.0]] * 5 + [[12.0]] * 60)
    e = errors[5:, 0]
    assert e[0] == pytest.approx(12.0)
    assert np.all(e >= -1e-12)  # never crosses to the other side: no overshoot
    assert np.all(np.diff(e) <= 1e-12)  # monotonic: no oscillation
    assert e[-1] < 0.5  # settled inside the deadband
    steps = np.array([p.step[0] for p in proposals[5:]])
    assert np.all(steps <= 0)  # every step the same way
    assert any(p.limited[0] for p in proposals[5:]) == (gain * 12.0 > 4.0)


def test_noise_inside_the_deadband_is_left_alone_and_its_edge_does_not_chatter():
    quiet = IntegralController(1, deadband=2.0, hysteresis=1.0)
    _, proposals = run(quiet, [[0.0]] * 500, noise=0.4)
    assert not any(p.any_step for p in proposals)
    # an error sitting at the deadband's edge, with noise: switched on once, then off for good
    edge = IntegralController(1, gain=0.3, deadband=2.0, hysteresis=1.0)
    _, proposals = run(edge, [[2.05]] * 400, noise=0.05, seed=3)
    on = np.array([p.any_step for p in proposals])
    assert on[0] and on.sum() < 10 and not on[20:].any()


def test_a_correction_beyond_the_clamp_is_flagged_for_the_operator():
    ctrl = IntegralController(1, gain=0.5, max_step=5.0, max_offset=30.0)
    errors, proposals = run(ctrl, [[80.0]] * 40)
    assert ctrl.offset[0] == pytest.approx(-30.0)  # clamped, not more
    assert proposals[-1].beyond[0] and not proposals[0].beyond[0]
    assert errors[-1, 0] == pytest.approx(50.0)  # what is left for a person to fix


def test_bad_settings_and_missing_measurements():
    with pytest.raises(ValueError, match="gain must be in"):
        IntegralController(1, gain=1.5)
    with pytest.raises(ValueError, match="hysteresis"):
        IntegralController(1, deadband=1.0, hysteresis=2.0)
    ctrl = IntegralController(2)
    p = ctrl.update([np.nan, 10.0])  # no measurement on x: no step there
    assert p.step[0] == 0.0 and p.step[1] < 0
