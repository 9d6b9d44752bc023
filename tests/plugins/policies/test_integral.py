"""The default correction policy, `integral`, fed ProcessStates directly: its signs, deadbands,
hysteresis, the hold of the offset while the speed corrects, what it names when its clamp stops a
needed step, its settings, and that it is installed as policy type `integral`."""

from __future__ import annotations

import math

import pytest

from dropwatch.config import ConfigError, parse_config
from dropwatch.monitor.rig import RigError, build_rig
from dropwatch.plugin_host import DEFAULT_PLUGINS, make_plugin_manager
from dropwatch.types import ProcessState
from dropwatch_plugins.policies.integral import IntegralPolicy, IntegralSettings

# explicit bands, so the tests do not lean on the defaults
BANDS = {"gain": 0.5, "deadband_um": 1.0, "hysteresis_um": 0.5, "max_step_um": 5.0,
         "max_offset_um": 50.0, "speed_gain": 0.5, "speed_deadband_m_s": 0.005,
         "speed_hysteresis_m_s": 0.0025, "speed_per_volt_m_s": 0.05, "max_step_V": 0.5,
         "max_offset_V": 3.0}


def policy(**options) -> IntegralPolicy:
    return IntegralPolicy(IntegralSettings(**{**BANDS, **options}))


def state(error_um=(0.0, 0.0), speed_error_m_s=0.0, offset_um=(0.0, 0.0), drive_offset_V=0.0,
          cycle=100):
    return ProcessState(nozzle="0", cycle=cycle, cycles=10, error_um=tuple(error_um),
                        error_std_um=(0.3, 0.3), speed_error_m_s=speed_error_m_s,
                        speed_std_m_s=0.001, trend_um_per_cycle=(0.0, 0.0),
                        offset_um=tuple(offset_um), drive_offset_V=drive_offset_V)


def test_a_landing_error_is_stepped_against_by_gain_times_error():
    p = policy().propose(state(error_um=(3.0, -4.0)))
    assert (p.dx_um, p.dy_um) == pytest.approx((-1.5, 2.0))  # positive error → negative step
    assert p.d_drive_V == 0.0 and p.beyond == () and p.any_step


def test_too_fast_lowers_the_drive_too_slow_raises_it():
    # 0.02 m/s too fast at 0.05 m/s per V is 0.4 V too much: half of it off
    p = policy().propose(state(speed_error_m_s=0.02))
    assert p.d_drive_V == pytest.approx(-0.5 * 0.02 / 0.05)
    p = policy().propose(state(speed_error_m_s=-0.01))
    assert p.d_drive_V == pytest.approx(0.5 * 0.01 / 0.05)
    p = policy(speed_per_volt_m_s=0.1).propose(state(speed_error_m_s=-0.01))
    assert p.d_drive_V == pytest.approx(0.5 * 0.01 / 0.1)  # a more sensitive head: less


def test_the_deadband_and_its_hysteresis():
    pol = policy(deadband_um=1.0, hysteresis_um=0.5)
    assert not pol.propose(state(error_um=(0.9, -0.9))).any_step  # inside: left alone
    assert pol.propose(state(error_um=(1.2, 0.0))).dx_um == pytest.approx(-0.6)  # outside: on
    # on: goes on until the error is the hysteresis inside the band
    assert pol.propose(state(error_um=(0.7, 0.0))).dx_um == pytest.approx(-0.35)
    assert pol.propose(state(error_um=(0.55, 0.0))).dx_um == pytest.approx(-0.275)
    assert not pol.propose(state(error_um=(0.45, 0.0))).any_step  # now off
    assert not pol.propose(state(error_um=(0.8, 0.0))).any_step  # and stays off in the band
    # each axis on its own
    p = pol.propose(state(error_um=(0.3, -2.0)))
    assert p.dx_um == 0.0 and p.dy_um == pytest.approx(1.0)


def test_the_speed_deadband_and_its_hysteresis():
    pol = policy(speed_deadband_m_s=0.005, speed_hysteresis_m_s=0.0025)
    assert pol.propose(state(speed_error_m_s=0.0045)).d_drive_V == 0.0
    assert pol.propose(state(speed_error_m_s=0.006)).d_drive_V < 0
    assert pol.propose(state(speed_error_m_s=0.003)).d_drive_V < 0  # still on
    assert pol.propose(state(speed_error_m_s=0.002)).d_drive_V == 0.0  # off
    assert pol.propose(state(speed_error_m_s=0.004)).d_drive_V == 0.0


def test_the_rate_limit_cuts_a_step_without_calling_it_beyond():
    p = policy(max_step_um=2.0, max_step_V=0.3).propose(
        state(error_um=(-20.0, 3.0), speed_error_m_s=-0.05), )
    assert p.d_drive_V == pytest.approx(0.3)  # wants 0.5
    p = policy(max_step_um=2.0).propose(state(error_um=(-20.0, 3.0)))
    assert (p.dx_um, p.dy_um) == pytest.approx((2.0, -1.5))
    assert p.beyond == ()  # the rate limit only slows it: more steps will follow


@pytest.mark.parametrize("hold", [True, False])
def test_the_offset_is_held_while_the_speed_corrects(hold):
    pol = policy(hold_offset_while_speed_corrects=hold)
    p = pol.propose(state(error_um=(4.0, -4.0), speed_error_m_s=-0.02))
    assert p.d_drive_V > 0
    if hold:
        assert (p.dx_um, p.dy_um) == (0.0, 0.0)
    else:
        assert (p.dx_um, p.dy_um) == pytest.approx((-2.0, 2.0))
    # the speed in its band: the offset moves, held or not
    p = pol.propose(state(error_um=(4.0, -4.0), speed_error_m_s=0.001))
    assert p.d_drive_V == 0.0 and (p.dx_um, p.dy_um) == pytest.approx((-2.0, 2.0))


def test_correct_speed_false_never_touches_the_drive_nor_holds_the_offset():
    pol = policy(correct_speed=False)
    for _ in range(20):
        p = pol.propose(state(error_um=(4.0, 0.0), speed_error_m_s=-0.5))
        assert p.d_drive_V == 0.0 and "speed" not in p.beyond
        assert p.dx_um == pytest.approx(-2.0)


def test_an_unknown_speed_error_is_no_drive_step():
    p = policy().propose(state(error_um=(4.0, 0.0), speed_error_m_s=math.nan))
    assert p.d_drive_V == 0.0 and p.dx_um == pytest.approx(-2.0)


@pytest.mark.parametrize("error_um, name", [((10.0, 0.0), "landing x"),
                                            ((0.0, -10.0), "landing y")])
def test_the_clamp_names_the_axis_it_stops(error_um, name):
    pol = policy(max_offset_um=4.0, max_step_um=3.0)
    offset, seen = [0.0, 0.0], []
    for _ in range(5):  # the error is not reduced: the plant needs more than 4 µm
        p = pol.propose(state(error_um=error_um, offset_um=offset))
        offset = [offset[0] + p.dx_um, offset[1] + p.dy_um]
        seen.append(p.beyond)
        assert max(abs(o) for o in offset) <= 4.0 + 1e-12
    assert seen[0] == ()  # 3 µm: within the clamp
    assert seen[1] == (name,)  # would be 6 µm: cut to 4 and named
    assert all(b == (name,) for b in seen[1:])
    assert "4 µm limit" in p.message and name.split()[1] + " offset" in p.message
    assert max(abs(o) for o in offset) == pytest.approx(4.0)


def test_the_clamp_names_the_speed_it_cannot_correct():
    pol = policy(max_offset_V=0.6, max_step_V=0.5, speed_gain=1.0)
    p = pol.propose(state(speed_error_m_s=-0.05))  # 1 V too little
    assert p.d_drive_V == pytest.approx(0.5) and p.beyond == ()
    p = pol.propose(state(speed_error_m_s=-0.025, drive_offset_V=0.5))  # the step applied
    assert p.d_drive_V == pytest.approx(0.1)  # up to the 0.6 V clamp
    assert p.beyond == ("speed",) and "0.6 V limit" in p.message
    p = pol.propose(state(speed_error_m_s=-0.02, drive_offset_V=0.6))
    assert p.d_drive_V == 0.0 and p.beyond == ("speed",)
    # the clamp of the drive lets the offset correct what it can
    p = pol.propose(state(error_um=(3.0, 0.0), speed_error_m_s=-0.02, drive_offset_V=0.6))
    assert p.beyond == ("speed",) and p.dx_um == pytest.approx(-1.5)


def test_the_policy_integrates_from_the_correction_in_effect_not_its_own_proposals():
    # A step the printer refused (or a restart that restored 4 µm) is what the state says is
    # in effect; the controller must not count what it proposed instead.
    pol = policy(max_offset_um=5.0, max_step_um=3.0)
    assert pol.propose(state(error_um=(6.0, 0.0))).dx_um == pytest.approx(-3.0)
    refused = pol.propose(state(error_um=(6.0, 0.0), offset_um=(0.0, 0.0)))
    assert refused.dx_um == pytest.approx(-3.0) and refused.beyond == ()  # not -2 to the clamp
    restored = pol.propose(state(error_um=(6.0, 0.0), offset_um=(-4.0, 0.0)))
    assert restored.dx_um == pytest.approx(-1.0) and restored.beyond == ("landing x",)


def test_back_inside_the_clamp_the_limit_clears():
    pol = policy(max_offset_um=4.0, max_step_um=5.0)
    assert pol.propose(state(error_um=(10.0, 0.0))).beyond == ("landing x",)
    p = pol.propose(state(error_um=(-6.0, 0.0)))  # the drift reversed
    assert p.beyond == () and p.dx_um == pytest.approx(3.0)


def test_the_clamp_is_still_named_while_the_offset_is_held():
    # (a held offset used not to be updated, and `beyond` forgot its clamp)
    pol = policy(max_offset_um=4.0, max_step_um=5.0)
    assert pol.propose(state(error_um=(10.0, 0.0))).beyond == ("landing x",)
    # the speed needs correcting now: the offset waits, but it is still at its clamp with the
    # landing 6 µm off
    p = pol.propose(state(error_um=(6.0, 0.0), speed_error_m_s=-0.02, offset_um=(-4.0, 0.0)))
    assert p.d_drive_V > 0 and p.dx_um == 0.0
    assert "landing x" in p.beyond


def test_settings_validation():
    with pytest.raises(ValueError, match=r"(?s)hysteresis_um.*deadband_um"):
        policy(deadband_um=1.0, hysteresis_um=2.0)
    with pytest.raises(ValueError, match=r"(?s)speed_hysteresis_m_s.*speed_deadband_m_s"):
        policy(speed_deadband_m_s=0.005, speed_hysteresis_m_s=0.01)
    policy(deadband_um=1.0, hysteresis_um=1.0)  # equal is allowed
    policy(deadband_um=0.0, hysteresis_um=0.0)  # no deadband at all too
    with pytest.raises(ValueError):
        policy(gain=0.0)
    with pytest.raises(ValueError):
        policy(max_step_V=0.0)


def sim_config(**correction):
    return {"rig": {"name": "t", "seed": 1},
            "scene": {"views": {"real": [0, 0, 320, 480], "mirror": [320, 0, 320, 480]}},
            "stage": {"type": "sim"}, "strobe": {"type": "sim"}, "camera": {"type": "sim"},
            "detector": {"type": "fast"}, "alarms": [{"type": "log"}, {"type": "sim"}],
            "process": {}, "correction": {"type": "integral", **correction}}


def config_error(registry, **correction) -> str:
    with pytest.raises(ConfigError) as info:
        parse_config(sim_config(**correction), registry, "rig.yaml")
    assert "\n" not in str(info.value)
    return str(info.value)


def test_settings_errors_through_the_config_name_the_key(registry):
    assert config_error(registry, gain=1.5).startswith("rig.yaml: correction.gain: 1.5 is invalid")
    msg = config_error(registry, gian=0.5)
    assert "correction.gian: unknown setting" in msg
    assert "hold_offset_while_speed_corrects" in msg  # the valid ones, listed
    # hysteresis above the deadband: caught with the config, naming the key and why
    msg = config_error(registry, deadband_um=1.0, hysteresis_um=2.0)
    assert msg.startswith("rig.yaml: correction.hysteresis_um: 2")
    assert "deadband_um" in msg
    msg = config_error(registry, speed_deadband_m_s=0.004, speed_hysteresis_m_s=0.005)
    assert msg.startswith("rig.yaml: correction.speed_hysteresis_m_s: 0.005")
    assert "speed_deadband_m_s" in msg


@pytest.mark.parametrize("option, key", [({"deadband_um": 0.3}, "hysteresis_um"),
                                         ({"speed_deadband_m_s": 0.0005},
                                          "speed_hysteresis_m_s")])
def test_a_deadband_below_the_default_hysteresis_is_a_config_error(registry, option, key):
    msg = config_error(registry, **option)
    assert f"correction.{key}" in msg or f"correction.{next(iter(option))}" in msg


def test_a_built_rig_has_the_configured_policy(registry):
    config = parse_config(sim_config(max_step_um=2.0), registry, "rig.yaml")
    assert config.policy.type == "integral" and config.policy.key == "correction"
    rig = build_rig(config, registry)
    try:
        assert isinstance(rig.policy, IntegralPolicy)
        assert rig.policy.settings.max_step_um == 2.0
    finally:
        rig.close()


def test_a_policy_without_a_target_that_takes_corrections_is_one_line_at_start(registry):
    # the steps would be counted by the process and applied by nobody
    data = {**sim_config(), "alarms": [{"type": "log"}]}
    with pytest.raises(RigError) as info:
        build_rig(parse_config(data, registry, "rig.yaml"), registry)
    assert "no alarm target takes them" in str(info.value) and "\n" not in str(info.value)


def test_a_target_interval_that_would_let_a_correction_expire_is_one_line_at_start(registry):
    data = {**sim_config(), "alarms": [{"type": "moonraker", "min_interval_s": 30,
                                        "check_commands": False}],
            "delivery": {"max_age_s": 20}}
    with pytest.raises(RigError) as info:
        build_rig(parse_config(data, registry, "rig.yaml"), registry)
    assert "min_interval_s 30" in str(info.value) and "max_age_s 20" in str(info.value)


def test_registered_as_the_default_plugin_integral_policy_as_policy_integral(registry):
    reg = registry.get("policy", "integral")
    assert reg is not None
    assert reg.factory is IntegralPolicy and reg.settings is IntegralSettings
    assert "integral" in registry.names("policy")
    assert DEFAULT_PLUGINS.get("integral_policy") == "dropwatch_plugins.policies.integral"
    assert make_plugin_manager().get_plugin("integral_policy") is not None
    # a blocked plugin is gone: the policy comes from that entry point and no other
    from dropwatch.plugin_host import build_registry
    blocked = build_registry(make_plugin_manager(block=["integral_policy"]))
    assert blocked.get("policy", "integral") is None
