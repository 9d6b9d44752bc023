"""The gcode sections through the real config loader: one-line errors for bad templates."""

import copy

import pytest

from cli_helpers import config_error
from dropwatch.config import parse_config
from dropwatch_plugins.gcode.settings import GcodeAlarmSettings, GcodeStageSettings

BASE = {
    "rig": {"name": "printer"},
    "scene": {"polarity": "dark", "views": {"real": [0, 0, 320, 480],
                                            "mirror": [320, 0, 320, 480]}},
    "stage": {"type": "gcode", "port": "/dev/ttyACM0"},
    "strobe": {"type": "sim"},
    "camera": {"type": "sim"},
    "detector": {"type": "paper"},
    "alarms": [{"type": "log"}, {"type": "gcode", "port": "/dev/ttyACM0",
                                 "on_event": {"out_of_tolerance": "M25"}}],
}


def config_with(**alarm):
    data = copy.deepcopy(BASE)
    data["alarms"][1].update(alarm)
    return data


def error_of(registry, data) -> str:
    return config_error(registry, data)


def test_a_valid_config_gets_the_documented_defaults(registry):
    config = parse_config(config_with(), registry, "rig.yaml")
    alarm = config.alarms[1].settings
    assert (alarm.flavor, alarm.corrections, alarm.max_step_um, alarm.min_interval_s,
            alarm.timeout_s, alarm.baudrate, alarm.line_numbers) == ("marlin", False, 5.0, 10.0,
                                                                     5.0, 115200, True)
    assert alarm.offset_lines_template() == "M206 X{offset_x_mm:.4f} Y{offset_y_mm:.4f}"
    assert config.plugins["stage"].settings.feedrate_mm_min == 600.0


def test_an_unknown_placeholder_is_a_one_line_config_error(registry):
    msg = error_of(registry, config_with(on_event={"out_of_tolerance": "M117 {message}"}))
    assert msg.startswith("rig.yaml: alarms[1].on_event: ")
    assert "out_of_tolerance: unknown placeholder {message}; allowed placeholders: cycle, tool" \
        in msg


@pytest.mark.parametrize("template, why", [
    ("M206 X{dx_um:.4f}", "unknown placeholder {dx_um}"),
    ("M206 X{dx_mm.real}", "unknown placeholder {dx_mm.real}"),
    ("M206 X{dx_mm!r}", "conversions are not allowed"),
    ("M206 X{dx_mm:d}", "cannot be formatted with numbers"),
    ("M206 X{dx_mm:*>9.4f}", "fill character '*' is not allowed"),
    ("M206 X{dx_mm} ; offset", "';' a comment"),
    ("N5 M206 X{dx_mm}", "carries its own line number"),
    ("M206 X{dx_mm", "write a literal brace"),
    # a retry of a half-absolute, half-relative template is safe for neither half
    ("M206 X{offset_x_mm:.4f} Y{dy_mm:.4f}", "use either {offset_*_mm} (absolute) or {d*_mm}"),
    ("M117 correction {seq}", "would send no head offset"),
])
def test_offset_templates_are_checked_at_load(registry, template, why):
    msg = error_of(registry, config_with(corrections=True, offset_template=template))
    assert msg.startswith("rig.yaml: alarms[1].offset_template: ") and why in msg


def test_other_section_mistakes_name_the_key(registry):
    assert "'pause' is not an event kind; valid kinds: out_of_tolerance" in error_of(
        registry, config_with(on_event={"pause": "M25"}))
    assert "corrections use offset_template" in error_of(
        registry, config_with(on_event={"correction": "M206"}))
    assert error_of(registry, config_with(flavor="custom", corrections=True)).startswith(
        "rig.yaml: alarms[1].offset_template: None is invalid")
    assert "'flavour': unknown setting" in error_of(registry, config_with(flavour="rrf")).replace(
        "alarms[1].flavour", "'flavour'")
    assert "two stage axes map to one printer axis" in error_of(
        registry, config_with(axes_map={"x": "X", "y": "-X", "z": "Z"}))


def test_every_setting_is_documented_with_a_default_except_the_port():
    for model in (GcodeStageSettings, GcodeAlarmSettings):
        for name, field in model.model_fields.items():
            assert field.description, f"{model.__name__}.{name}"
            assert field.is_required() == (name == "port"), name


def test_the_drive_settings_default_to_no_template_and_documented_limits(registry):
    alarm = parse_config(config_with(), registry, "rig.yaml").alarms[1].settings
    assert (alarm.drive_template, alarm.max_drive_step_V, alarm.max_drive_offset_V) == (
        None, 1.0, 5.0)
    ok = config_with(corrections=True, drive_template="SET_DRIVE DELTA={d_drive_V:.3f}\n"
                     "M117 drive {drive_offset_V:+.2f} V T{tool} {cycle}")
    assert parse_config(ok, registry, "rig.yaml").alarms[1].settings.drive_template


@pytest.mark.parametrize("template, why", [
    ("SET_DRIVE DELTA={d_drive_mV:.3f}", "unknown placeholder {d_drive_mV}; allowed "
     "placeholders: cycle, d_drive_V, drive_offset_V, seq, tool"),
    ("M206 X{dx_mm:.4f}", "unknown placeholder {dx_mm}"),  # the drive line has no head values
    ("SET_DRIVE DELTA={d_drive_V:.3f} ; volts", "';' a comment"),
    ("SET_DRIVE DELTA={d_drive_V:*>9.3f}", "fill character '*' is not allowed"),
    ("SET_DRIVE DELTA={d_drive_V:.3f} " + "X" * 80, "longer than 80 characters"),
])
def test_drive_templates_are_checked_at_load(registry, template, why):
    msg = error_of(registry, config_with(corrections=True, drive_template=template))
    assert msg.startswith("rig.yaml: alarms[1].drive_template: ") and why in msg
    assert "\n" not in msg


def test_the_process_event_kinds_may_have_templates(registry):
    kinds = {"process_drift": "M117 drift {cycle}", "correction_limit": "M117 limit",
             "nozzle_fault": "M25"}
    config = parse_config(config_with(on_event=kinds), registry, "rig.yaml")
    assert config.alarms[1].settings.on_event == kinds


@pytest.mark.parametrize("drive, mode", [(None, "absolute"), ("M1001 O{drive_offset_V:.3f}",
                                                              "absolute"),
                                         ("M1001 D{d_drive_V:.3f}", "relative")])
def test_a_drive_step_makes_the_corrections_relative(drive, mode):
    # The core resends only absolute commands; a resent D step could apply twice.
    settings = GcodeAlarmSettings(port="/dev/ttyACM0", corrections=True, drive_template=drive)
    assert settings.correction_mode() == mode
