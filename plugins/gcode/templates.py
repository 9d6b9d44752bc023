"""The alarm target's G-code templates: the only text it ever sends to the printer.

A template is checked when the config is loaded: its placeholders must be among the numeric
fields below (never anything from an event's text), a format spec must fit a number, and the
rendered lines must survive the wire: no ``*`` (it starts the checksum), no ``;`` (a comment
would swallow the checksum), printable ASCII only, short enough for Marlin's line buffer. The
samples cannot show every value, so each format spec is also checked for what any number renders
as (:mod:`..template_text`: no newline fill, no ``c`` type).
A template may hold several lines (a YAML block); each is sent and acknowledged in turn.
"""

from __future__ import annotations

import string
from typing import Mapping

from ..template_text import check_literal, check_spec

EVENT_FIELDS: dict[str, object] = {"cycle": 123456, "tool": 0}
# {seq}: the correction's number, counted across runs, for a printer-side macro that skips a
# number it has seen (then a relative template may be sent again safely).
OFFSET_FIELDS: dict[str, object] = {
    **EVENT_FIELDS, "seq": 123456,
    **{f"d{axis}_mm": -123.456789 for axis in "xyz"},  # this correction's step
    **{f"offset_{axis}_mm": -123.456789 for axis in "xyz"},  # running offset after the step
}
DRIVE_FIELDS: dict[str, object] = {
    **EVENT_FIELDS, "seq": 123456,
    "d_drive_V": -123.456789,  # this correction's drive-voltage step
    "drive_offset_V": -123.456789,  # running drive-voltage change since start, after the step
}
PRESETS = {
    # M206 (home offset) and G10 (tool offset) set an absolute offset: they get the running sum.
    "marlin": "M206 X{offset_x_mm:.4f} Y{offset_y_mm:.4f}",
    "rrf": "G10 P{tool} X{offset_x_mm:.4f} Y{offset_y_mm:.4f}",
    # SET_GCODE_OFFSET X= sets Klipper's offset too (X_ADJUST= would add a step, which a
    # retry after a lost answer could apply twice).
    "klipper": "SET_GCODE_OFFSET X={offset_x_mm:.4f} Y={offset_y_mm:.4f}",
}
ABSOLUTE_FIELDS = {f"offset_{axis}_mm" for axis in "xyz"}
RELATIVE_FIELDS = {f"d{axis}_mm" for axis in "xyz"}
# No firmware has a standard drive-voltage command, so drive_template has no preset: it names the
# printer's own command, e.g. a Klipper macro `SET_DRIVE DELTA={d_drive_V:.3f}` or an RRF macro
# behind a free M-code (`M1001 D{d_drive_V:.3f}` runs sys/M1001.g with param.D).
MAX_LINE = 80  # Marlin's MAX_CMD_SIZE is 96 with "N<n> " and "*<cs>"; it drops what overflows


def placeholders(template: str) -> set[str]:
    """The field names a checked template uses."""
    return {name for _, name, _, _ in string.Formatter().parse(template) if name is not None}


def render(template: str, values: Mapping[str, object]) -> list[str]:
    """The command lines of ``template`` with ``values`` filled in (blank lines dropped)."""
    text = template.format(**values)
    return [line.strip() for line in text.splitlines() if line.strip()]


def check(template: str, fields: Mapping[str, object]) -> str:
    """Return ``template`` if it only uses ``fields`` and renders to sendable lines; raise
    ValueError with a one-line reason otherwise."""
    try:
        parts = list(string.Formatter().parse(template))
    except ValueError as exc:
        raise ValueError(f"{exc} (write a literal brace as {{{{ or }}}})") from None
    allowed = ", ".join(sorted(fields))
    check_literal("".join(literal for literal, _, _, _ in parts))
    for _, name, spec, conversion in parts:
        if name is None:
            continue
        if name not in fields:
            raise ValueError(f"unknown placeholder {{{name}}}; allowed placeholders: {allowed}")
        if conversion:
            raise ValueError(f"{{{name}!{conversion}}}: conversions are not allowed, only a "
                             f"format spec such as {{{name}:.4f}}")
        if spec and "{" in spec:
            raise ValueError(f"{{{name}:{spec}}}: nested placeholders are not allowed")
        if spec:
            check_spec(name, spec)  # no fill, type or width that renders a line break
    lines = []
    for sample in (fields, {name: type(v)(0) for name, v in fields.items()}):  # wide and narrow
        try:
            lines += render(template, sample)
        except (ValueError, TypeError, KeyError, IndexError) as exc:
            raise ValueError(f"cannot be formatted with numbers: {exc}") from None
    if not lines:
        raise ValueError("the template is empty")
    for line in lines:
        bad = sorted({c for c in line if c in "*;" or not " " <= c <= "~"})
        if bad:
            raise ValueError(f"line {line!r} holds {''.join(bad)!r}: '*' starts the checksum, "
                             "';' a comment, and only printable ASCII is sent")
        if line[0] in "Nn" and line[1:2].isdigit():
            raise ValueError(f"line {line!r} carries its own line number; the link numbers lines")
        if len(line) > MAX_LINE:
            raise ValueError(f"line {line!r} is longer than {MAX_LINE} characters")
    return template
