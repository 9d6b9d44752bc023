"""Reading the printer's offset back: the parsers on each firmware's own output lines, and
read_offset against the Marlin and RepRapFirmware emulators through a real pty."""

import pytest

from dropwatch_plugins.gcode.link import GcodeLink
from dropwatch_plugins.gcode.offset_readback import (OffsetReport, parse_offset, query_lines,
                                                     read_offset)
from dropwatch_plugins.gcode.protocol import frame
from emulators.marlin import Marlin
from emulators.pty_peer import PtyPeer
from emulators.rrf import RepRapFirmware

# M503 of Marlin 2.1: MarlinSettings::report (Marlin/src/module/settings.cpp) prints each
# section as report_heading's "echo:; <heading>:" and the command line after report_echo_start's
# "echo:"; M206_report (Marlin/src/gcode/geometry/M206_M428.cpp) gives "  M206 X… Y… Z…" with
# LINEAR_UNIT values at serial print's two decimals.
MARLIN_M503 = [
    "echo:; Linear Units:",
    "echo:  G21 ; (mm)",
    "echo:; Temperature Units:",
    "echo:  M149 C ; Units in Celsius",
    "echo:; Steps per unit:",
    "echo:  M92 X80.00 Y80.00 Z400.00 E93.00",
    "echo:; Home offset:",
    "echo:  M206 X0.01 Y-0.03 Z1.25",
    "echo:; Z-Probe Offset:",
    "echo:  M851 X-32.20 Y-40.00 Z-2.75 ; (mm)",
    "ok",
]


def test_query_lines_per_flavor():
    assert query_lines("marlin") == ["M503"]
    assert query_lines("rrf", tool=2) == ["G10 P2"]  # no axis, R or S word: a report
    assert query_lines("klipper") == [] and query_lines("custom") == []  # Klipper: Moonraker
    with pytest.raises(ValueError, match="unknown G-code flavor 'smoothie'"):
        query_lines("smoothie")


def test_marlin_m503_home_offset_in_micrometres_at_two_decimals():
    report = parse_offset("marlin", MARLIN_M503)
    assert report.offset_um == pytest.approx({"X": 10.0, "Y": -30.0, "Z": 1250.0})
    assert report.resolution_um == pytest.approx(5.0)  # half of Marlin's 0.01 mm
    assert list(report.offset_um) == ["X", "Y", "Z"]


def test_marlin_bare_m206_report_and_other_builds():
    # M206 with no words (2.1): M206_report(forReplay=true), no heading and no "echo:".
    assert parse_offset("marlin", ["  M206 X0.00 Y0.00 Z-0.10", "ok"]) == OffsetReport(
        {"X": 0.0, "Y": 0.0, "Z": pytest.approx(-100.0)}, pytest.approx(5.0))
    # A delta (not IS_CARTESIAN) prints Z alone; a build with more axes goes on with A…: X Y Z.
    assert parse_offset("marlin", ["echo:  M206 Z0.50"]).offset_um == pytest.approx({"Z": 500.0})
    six = parse_offset("marlin", ["echo:  M206 X1.00 Y2.00 Z3.00 A4.00 B5.00 C6.00"])
    assert six.offset_um == pytest.approx({"X": 1000.0, "Y": 2000.0, "Z": 3000.0})
    # SERIAL_FLOAT_PRECISION does not reach M206's line, but a build printing 3 decimals
    # (or OctoPrint's virtual printer, str(float)) gets the resolution it printed: the coarsest.
    assert parse_offset("marlin", ["echo: M206 X0.012 Y0.0 Z0.0"]).resolution_um == (
        pytest.approx(50.0))


def test_marlin_report_in_inches_is_converted():
    lines = ["echo:; Linear Units:", "echo:  G20 ; (in)", "echo:; Home offset:",
             "echo:  M206 X0.01 Y0.00 Z-0.02"]  # INCH_MODE_SUPPORT after G20: LINEAR_UNIT in in
    report = parse_offset("marlin", lines)
    assert report.offset_um == pytest.approx({"X": 254.0, "Y": 0.0, "Z": -508.0})
    assert report.resolution_um == pytest.approx(127.0)


def test_no_report_is_none():
    assert parse_offset("marlin", ['echo:Unknown command: "M503"', "ok"]) is None  # DISABLE_M503
    assert parse_offset("marlin", ["X:0.00 Y:0.00 Z:0.00 E:0.00 Count X:0 Y:0 Z:0", "ok"]) is None
    assert parse_offset("marlin", []) is None
    assert parse_offset("klipper", ["M206 X1.00 Y1.00 Z1.00"]) is None


# GCodes::SetOrReportOffsets (RepRapFirmware src/GCodes/GCodes.cpp): "Tool %d" then, for G10,
# ": offsets" and " %c%.3f" per visible axis, then the heaters; 3.3 printed "Tool %d offsets:".
@pytest.mark.parametrize("line", [
    "Tool 0: offsets X0.125 Y-0.250 Z0.000, active/standby temperature(s) 0.0/0.0",  # 3.4, 3.5
    "Tool 0: offsets X0.125 Y-0.250 Z0.000 U0.000",  # no heater, a fourth axis
    "Tool 0 offsets: X0.125 Y-0.250 Z0.000, active/standby temperature(s): 0.0/0.0",  # 3.3
])
def test_rrf_tool_offsets_at_three_decimals(line):
    report = parse_offset("rrf", [line, "ok"], tool=0)
    assert report.offset_um == pytest.approx({"X": 125.0, "Y": -250.0, "Z": 0.0})
    assert report.resolution_um == pytest.approx(0.5)


def test_rrf_report_of_another_tool_or_an_error_is_none():
    assert parse_offset("rrf", ["Tool 1: offsets X1.000 Y0.000 Z0.000"], tool=0) is None
    assert parse_offset("rrf", ["Error: G10: Invalid tool number", "ok"], tool=3) is None


@pytest.fixture
def on_pty(tmp_path):
    """on_pty(device) → a GcodeLink on a pty the device answers on, closed after the test."""
    opened = []

    def make(device):
        peer = PtyPeer(device, link=tmp_path / "ttyPRINTER")
        device.attach(peer.send)
        link = GcodeLink(peer.port)
        opened.append((peer, link))
        return link

    yield make
    for peer, link in opened:
        link.close()
        peer.close()


def test_marlin_emulator_answers_m206_and_m503_as_marlin_2_1(on_pty):
    marlin = Marlin()
    link = on_pty(marlin)
    said = link.command("M206 X0.02 Y-0.01", timeout_s=2.0).lines
    assert said == ["X:0.02 Y:-0.01 Z:0.00 E:0.00 Count X:0 Y:0 Z:0", "ok"]  # the position
    assert link.command("M206", timeout_s=2.0).lines == ["M206 X0.02 Y-0.01 Z0.00", "ok"]
    report = link.command("M503", timeout_s=2.0).lines
    assert report[report.index("echo:; Home offset:") + 1] == "echo:  M206 X0.02 Y-0.01 Z0.00"
    assert report[:2] == ["echo:; Linear Units:", "echo:  G21 ; (mm)"] and report[-1] == "ok"
    assert "M206 X0.02 Y-0.01 Z0.00" in link.command("M503 S0", timeout_s=2.0).lines


def test_read_offset_from_the_marlin_emulator(on_pty):
    marlin = Marlin()
    link = on_pty(marlin)
    assert read_offset(link, "marlin", 0, timeout_s=2.0).offset_um == pytest.approx(
        {"X": 0.0, "Y": 0.0, "Z": 0.0})
    link.command("M206 X0.012 Y-0.004", timeout_s=2.0)
    report = read_offset(link, "marlin", 0, timeout_s=2.0)
    # Marlin holds 12 and -4 µm but prints hundredths: the readback is good to its resolution.
    assert report.offset_um == pytest.approx({"X": 10.0, "Y": 0.0, "Z": 0.0})
    assert report.resolution_um == pytest.approx(5.0)
    assert marlin.executed[-1] == "M503"


def test_read_offset_none_where_the_printer_refuses_or_cannot_say(on_pty):
    marlin = Marlin()
    link = on_pty(marlin)
    marlin.refuse("M503", "Printer halted. kill() called!")
    assert read_offset(link, "marlin", 0, timeout_s=2.0) is None
    assert marlin.refused == ["M503"]
    assert read_offset(link, "klipper", 0, timeout_s=2.0) is None  # nothing sent for it
    assert marlin.received == [b"N0 M110 N0*125", frame("M503", 1).rstrip()]


def test_read_offset_from_the_rrf_emulator(on_pty):
    rrf = RepRapFirmware(tools=2)
    link = on_pty(rrf)
    link.command("G10 P1 X0.0125 Y-0.5", timeout_s=2.0)
    assert rrf.tool_offsets[1] == {"X": 0.0125, "Y": -0.5, "Z": 0.0}
    report = read_offset(link, "rrf", 1, timeout_s=2.0)
    assert report.offset_um == pytest.approx({"X": 12.5, "Y": -500.0, "Z": 0.0}, abs=0.5)
    assert report.resolution_um == pytest.approx(0.5)
    assert rrf.executed[-1] == "G10 P1"
    assert read_offset(link, "rrf", 0, timeout_s=2.0).offset_um == pytest.approx(
        {"X": 0.0, "Y": 0.0, "Z": 0.0})
    assert read_offset(link, "rrf", 5, timeout_s=2.0) is None  # "Error: G10: Invalid tool…"
    old = RepRapFirmware(version="3.3")
    old.tool_offsets[0]["Z"] = -0.2
    link33 = on_pty(old)
    assert read_offset(link33, "rrf", 0, timeout_s=2.0).offset_um["Z"] == pytest.approx(-200.0)


def test_the_emulator_refuses_as_told_and_answers_unknown_commands_as_marlin(on_pty):
    marlin = Marlin()
    link = on_pty(marlin)
    marlin.refuse("M25", times=1)
    refused = link.command("M25", timeout_s=2.0)
    assert refused.errors == ["Error:Printer halted. kill() called!"] and refused.lines == ["ok"]
    assert link.command("M25", timeout_s=2.0).errors == []  # once only
    assert marlin.refused == ["M25"] and marlin.executed.count("M25") == 1
    unknown = link.command("XYZ", timeout_s=2.0)
    assert unknown.errors == ['echo:Unknown command: "XYZ"'] and unknown.lines == ["ok"]
