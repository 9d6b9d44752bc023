"""Config errors are one line naming the key path, the value, the problem and the choices."""

import copy

import pytest

from dropwatch import Registration, hookimpl
from dropwatch.config import ConfigError, load_config, parse_config
from dropwatch.plugin_host import build_registry, make_plugin_manager

from helpers import ToyPlugin, ToySettings, toy_config


@pytest.fixture
def registry():
    return build_registry(make_plugin_manager([ToyPlugin()], installed=False))


def error_of(data, registry) -> str:
    with pytest.raises(ConfigError) as info:
        parse_config(data, registry, "rig.yaml")
    text = str(info.value)
    assert "\n" not in text
    return text


def edited(**changes):
    data = copy.deepcopy(toy_config())
    for path, value in changes.items():
        node = data
        *parents, last = path.split("__")
        for p in parents:
            node = node[int(p)] if p.isdigit() else node[p]
        if value is KeyError:
            del node[last]
        else:
            node[last] = value
    return data


def test_valid_config_gives_each_role_its_validated_settings(registry):
    config = parse_config(toy_config(), registry, "rig.yaml")
    assert config.plugins["camera"].settings.speed_um_s == 5.0
    assert config.plugins["stage"].settings.speed_um_s == 100.0  # the default
    assert config.core.monitor.delays_us == (400.0, 700.0)
    assert [a.type for a in config.alarms] == ["toy"]


def test_unknown_plugin_names_key_value_and_choices(registry):
    msg = error_of(edited(stage__type="simm"), registry)
    assert msg == ("rig.yaml: stage.type: 'simm' is not a known stage plugin; "
                   "valid choices: toy")


def test_unknown_setting_lists_valid_settings(registry):
    msg = error_of(edited(camera__sped_um_s=3), registry)
    assert msg.startswith("rig.yaml: camera.sped_um_s: unknown setting (value 3)")
    assert msg.endswith("valid settings: mode, speed_um_s")


def test_mistyped_setting_names_value_and_problem(registry):
    msg = error_of(edited(camera__speed_um_s="fast"), registry)
    assert msg.startswith("rig.yaml: camera.speed_um_s: 'fast' is invalid:")
    assert "number" in msg


def test_bad_choice_lists_the_valid_ones(registry):
    msg = error_of(edited(detector__mode="c"), registry)
    assert "detector.mode: 'c' is invalid" in msg and "'a' or 'b'" in msg
    msg = error_of(edited(scene__polarity="grey"), registry)
    assert msg == ("rig.yaml: scene.polarity: 'grey' is not a valid choice; valid choices: "
                   "dark, bright")


def test_missing_section_and_missing_type(registry):
    msg = error_of(edited(detector=KeyError), registry)
    assert msg.startswith("rig.yaml: detector: missing section; required sections:")
    msg = error_of(edited(strobe={"speed_um_s": 1}), registry)
    assert msg.startswith("rig.yaml: strobe.type: missing") and msg.endswith("valid choices: toy")


def test_alarm_errors_name_the_list_index(registry):
    data = edited()
    data["alarms"].append({"type": "toy", "mode": 7})
    assert "alarms[1].mode: 7 is invalid" in error_of(data, registry)


def test_core_section_errors(registry):
    assert "unknown section (value" in error_of(edited(extra_section={}), registry)
    msg = error_of(edited(monitor={"delays_us": [400, 400]}), registry)
    assert msg.startswith("rig.yaml: monitor.delays_us: [400, 400] is invalid")
    msg = error_of(edited(monitor={"tolerance": {"box_um": {"w": [0, 1]}}}), registry)
    assert "monitor.tolerance.box_um.w" in msg
    msg = error_of(edited(scene__views={"real": [0, 0, 10, 10]}), registry)
    assert "scene.views" in msg and "'real' and 'mirror'" in msg


def test_yaml_file_errors(tmp_path, registry):
    bad = tmp_path / "bad.yaml"
    bad.write_text("rig: {name: [unclosed\n")
    with pytest.raises(ConfigError, match=r"bad.yaml: line \d+ is not valid YAML"):
        load_config(bad, registry)
    with pytest.raises(ConfigError, match="cannot read"):
        load_config(tmp_path / "absent.yaml", registry)
    listy = tmp_path / "list.yaml"
    listy.write_text("- 1\n- 2\n")
    with pytest.raises(ConfigError, match="top level must be a mapping"):
        load_config(listy, registry)


# -- the closed loop's sections: process and correction ----------------------------------------


class ToyPolicyPlugin:
    @hookimpl
    def dropwatch_policies(self):
        yield Registration("steady", ToyPolicy, ToySettings, "A toy policy.")


class ToyPolicy:
    def __init__(self, settings, context):
        self.settings = settings

    def propose(self, state):
        return None


@pytest.fixture
def policy_registry():
    return build_registry(make_plugin_manager([ToyPlugin(), ToyPolicyPlugin()],
                                              installed=False))


def test_process_and_correction_sections_are_optional(policy_registry):
    config = parse_config(toy_config(), policy_registry, "rig.yaml")
    assert config.core.process is None and config.policy is None  # open loop, no statistics
    config = parse_config(edited(process={}), policy_registry, "rig.yaml")
    assert config.core.process.subgroup_cycles >= 2 and config.policy is None
    config = parse_config({**edited(process={"subgroup_cycles": 5}),
                           "correction": {"type": "steady", "speed_um_s": 3}},
                          policy_registry, "rig.yaml")
    assert config.core.process.subgroup_cycles == 5
    assert config.policy.type == "steady" and config.policy.key == "correction"
    assert config.policy.settings.speed_um_s == 3.0


def test_correction_without_process_is_one_line_naming_correction(policy_registry):
    msg = error_of({**toy_config(), "correction": {"type": "steady"}}, policy_registry)
    assert msg.startswith("rig.yaml: correction: ")
    assert "process" in msg
    # the hint is valid YAML (it once read `process: {{}}`)
    assert "`process: {}`" in msg


def test_unknown_policy_type_lists_the_valid_ones(policy_registry):
    msg = error_of({**edited(process={}), "correction": {"type": "integrl"}}, policy_registry)
    assert msg == ("rig.yaml: correction.type: 'integrl' is not a known policy plugin; "
                   "valid choices: steady")
    msg = error_of({**edited(process={}), "correction": {"gain": 0.5}}, policy_registry)
    assert msg.startswith("rig.yaml: correction.type: missing") and msg.endswith(
        "valid choices: steady")


def test_policy_setting_errors_name_the_correction_key(policy_registry):
    msg = error_of({**edited(process={}), "correction": {"type": "steady", "mode": "c"}},
                   policy_registry)
    assert "correction.mode: 'c' is invalid" in msg


def test_bad_process_options_name_their_key(policy_registry):
    msg = error_of(edited(process={"subgroup_cycles": 1}), policy_registry)
    assert msg.startswith("rig.yaml: process.subgroup_cycles: 1 is invalid")
    msg = error_of(edited(process={"chart": "cusum"}), policy_registry)
    assert msg.startswith("rig.yaml: process.chart: 'cusum' is invalid")
    assert "'ewma' or 'xbar_s'" in msg
    msg = error_of(edited(process={"subgroup": 5}), policy_registry)
    assert msg.startswith("rig.yaml: process.subgroup: unknown setting")
    assert "subgroup_cycles" in msg  # among the valid ones
    msg = error_of(edited(process={"target_um": [1.0, float("nan")]}), policy_registry)
    assert msg == "rig.yaml: process.target_um[1]: nan is invalid: must be a finite number"
    msg = error_of(edited(process={"max_missing_fraction": 0}), policy_registry)
    assert msg.startswith("rig.yaml: process.max_missing_fraction: 0 is invalid")
