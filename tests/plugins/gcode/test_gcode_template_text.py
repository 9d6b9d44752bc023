"""A template's format spec or literal text that could render a line break or another control
character is refused at load (issue 15, item 7), for the gcode and the moonraker target alike:
the samples a template is rendered with cannot show it (``{cycle:\\n>12}`` splits only while
the cycle number is short)."""

import copy

import pytest
from pydantic import ValidationError

from cli_helpers import config_error
from dropwatch_plugins.gcode.templates import EVENT_FIELDS, check, render
from dropwatch_plugins.moonraker import MoonrakerAlarmSettings

BASE = {
    "rig": {"name": "printer"},
    "scene": {"polarity": "dark", "views": {"real": [0, 0, 320, 480],
                                            "mirror": [320, 0, 320, 480]}},
    "stage": {"type": "sim"}, "strobe": {"type": "sim"}, "camera": {"type": "sim"},
    "detector": {"type": "paper"},
    "alarms": [{"type": "gcode", "port": "/dev/ttyACM0", "on_event": {}}],
}

REFUSED = [
    ("M117 {cycle:\n>12}", r"fill character '\n' is not allowed"),
    ("M117 {cycle:\r^12}", r"fill character '\r' is not allowed"),
    ("M117 {cycle:\x00<9}", r"fill character '\x00' is not allowed"),
    ("M117 {cycle:;>9}", "fill character ';' is not allowed"),
    ("M117 {cycle:c}", "type 'c' is not allowed"),  # cycle 10 renders as a newline
    ("M117 {cycle:n}", "type 'n' is not allowed"),  # the locale's separators
    ("M117 {cycle:>99999999}", "width 99999999 is over 40"),
    ("M117 {cycle:.99999999f}", "precision 99999999 is over 12"),
    ("M117 a\x0bM25", r"holds '\x0b'"),  # splitlines splits on it: a second command
    ("M117 a\rM25", r"holds '\r'"),
]


def test_a_newline_fill_really_splits_a_command_at_a_short_cycle_number():
    # what the check prevents: the samples (123456 and 0) do not show it as a bad line
    assert render("M117 {cycle:\n>12}", {"cycle": 5, "tool": 0}) == ["M117", "5"]


@pytest.mark.parametrize("template, why", REFUSED, ids=[r[1][:24] for r in REFUSED])
def test_a_gcode_template_that_could_render_a_control_character_is_refused(registry,
                                                                          template, why):
    data = copy.deepcopy(BASE)
    data["alarms"][0]["on_event"] = {"out_of_tolerance": template}
    msg = config_error(registry, data)
    assert msg.startswith("rig.yaml: alarms[0].on_event: ") and "\n" not in msg
    assert why in msg


@pytest.mark.parametrize("template, why", REFUSED, ids=[r[1][:24] for r in REFUSED])
def test_a_moonraker_script_that_could_render_a_control_character_is_refused(template, why):
    with pytest.raises(ValidationError) as exc:
        MoonrakerAlarmSettings(scripts={"out_of_tolerance": template})
    assert why in str(exc.value)


@pytest.mark.parametrize("template", ["M117 {cycle: >8}", "M117 {cycle:08d}", "M117 {cycle:_>6}",
                                      "M25\nM117 {cycle:+d}", "M117 {cycle:x}"])
def test_specs_and_lines_that_render_one_printable_line_per_command_are_taken(template):
    assert check(template, EVENT_FIELDS) == template
    assert MoonrakerAlarmSettings(scripts={"out_of_tolerance": template}).scripts[
        "out_of_tolerance"] == template
