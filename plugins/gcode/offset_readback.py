"""Reading the printer's own offset back over the serial link, so the running offset can be
reconciled with what the printer holds (at start, and after a delivery whose fate is unknown).

What each firmware prints, from its source:

- Marlin 2.1 (``Marlin/src/gcode/geometry/M206_M428.cpp``, ``M206_report``; headings from
  ``GcodeSuite::report_heading`` in ``Marlin/src/gcode/gcode.cpp``): ``M503`` lists every
  setting (``MarlinSettings::report`` in ``Marlin/src/module/settings.cpp``), the home offset as
  ``echo:; Home offset:`` then ``echo:  M206 X0.00 Y0.00 Z0.00``, in the units the report's
  ``echo:  G21 ; (mm)`` (or ``G20 ; (in)``) line names, two decimals. In 2.1, ``M206`` with no
  words prints the same line as a replayable one, without ``echo:`` or heading (``  M206 X0.00
  Y0.00 Z0.00``); older builds answer a bare M206 otherwise. A non-Cartesian build prints
  ``M206 Z…`` alone.
- RepRapFirmware (``GCodes::SetOrReportOffsets`` in ``src/GCodes/GCodes.cpp``): ``G10 P<tool>``
  with no axis (nor R/S) words reports ``Tool 0: offsets X0.000 Y0.000 Z0.000, active/standby
  temperature(s) 0.0/0.0`` (3.4 and later; 3.3 printed ``Tool 0 offsets: X0.000 …``), three
  decimals, mm.
- Klipper: nothing over its serial G-code port; its offset is read through Moonraker.

Pure parsers, and :func:`read_offset`, the one function that talks to the printer.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Iterable

from dropwatch.api import units

from .link import GcodeLink

AXES = ("X", "Y", "Z")
FLAVORS = ("marlin", "rrf", "klipper", "custom")
INCH_MM = 25.4

_ECHO = re.compile(r"^echo:\s*", re.IGNORECASE)
_M206 = re.compile(r"^M206((?:\s+[A-Z]-?\d+(?:\.\d*)?)+)\s*(?:;.*)?$")
_UNITS = re.compile(r"^G2([01])\b")  # Marlin's "Linear Units" line: G20 inches, G21 mm
_RRF_TOOL = re.compile(r"^Tool\s+(\d+)(?::\s*offsets|\s+offsets:)((?:\s+[A-Z]-?\d+(?:\.\d*)?)+)")
_WORD = re.compile(r"([A-Z])(-?\d+(?:\.(\d*))?)")


@dataclass(frozen=True)
class OffsetReport:
    offset_um: dict[str, float]  # printer axes the report gave (X, Y, Z; a delta: Z alone), µm
    resolution_um: float  # half a unit of the coarsest last printed decimal, µm


def query_lines(flavor: str, tool: int = 0) -> list[str]:
    """The command(s) whose replies report ``flavor``'s offset; [] where the serial port has
    none (Klipper, custom)."""
    _check(flavor)
    if flavor == "marlin":
        # M503 rather than a bare M206: it reports on every Marlin since 1.1 (a bare M206 does
        # in 2.1, not in every older build), and it says which units the numbers are in.
        return ["M503"]
    if flavor == "rrf":
        return [f"G10 P{int(tool)}"]
    return []


def parse_offset(flavor: str, lines: Iterable[str], tool: int = 0) -> OffsetReport | None:
    """The offset reported in ``lines`` (what the printer said to :func:`query_lines`), or None
    when they hold no report."""
    _check(flavor)
    if flavor == "marlin":
        return _parse_marlin(lines)
    if flavor == "rrf":
        return _parse_rrf(lines, tool)
    return None


def read_offset(link: GcodeLink, flavor: str, tool: int, timeout_s: float) -> OffsetReport | None:
    """Ask the printer on ``link`` for its offset. None when the firmware cannot report it over
    serial or did not (a refused or unknown query); the link's TimeoutError, ConnectionError and
    PrinterPaused pass through."""
    lines: list[str] = []
    for command in query_lines(flavor, tool):
        lines += link.command(command, timeout_s).lines
    return parse_offset(flavor, lines, tool)


def _check(flavor: str) -> None:
    if flavor not in FLAVORS:
        raise ValueError(f"unknown G-code flavor {flavor!r}; one of {', '.join(FLAVORS)}")


def _parse_marlin(lines: Iterable[str]) -> OffsetReport | None:
    scale = 1.0
    found = None
    for line in lines:
        text = _ECHO.sub("", line.strip()).strip()
        units_line = _UNITS.match(text)
        if units_line:
            scale = INCH_MM if units_line.group(1) == "0" else 1.0
        match = _M206.match(text)
        if match:
            found = _report(match.group(1), scale)  # the last one: the report follows any echo
    return found


def _parse_rrf(lines: Iterable[str], tool: int) -> OffsetReport | None:
    for line in lines:
        match = _RRF_TOOL.match(line.strip())
        if match and int(match.group(1)) == tool:
            return _report(match.group(2), 1.0)
    return None


def _report(words: str, scale: float) -> OffsetReport | None:
    offset_um: dict[str, float] = {}
    resolution_mm = 0.0
    for letter, value, decimals in _WORD.findall(words):
        if letter in AXES and letter not in offset_um:
            offset_um[letter] = units.mm_to_um(float(value) * scale)
            resolution_mm = max(resolution_mm, 0.5 * 10.0 ** -len(decimals) * scale)
    if not offset_um:
        return None
    return OffsetReport({axis: offset_um[axis] for axis in AXES if axis in offset_um},
                        units.mm_to_um(resolution_mm))
